//! NumPy `.npz` files for `liga-ref run` and `compare`, as written by `numpy.savez` or
//! `numpy.savez_compressed`.
//!
//! Reading accepts `float64` and `float32` arrays (float32 is widened to f64, which is
//! exact), integer arrays of any width, signed or not, and `bool` arrays; C or Fortran
//! order, any rank. Every array becomes f64 (the oracle computes in f64), exactly: an
//! integer array is accepted only if every element has |x| ≤ 2^53 (beyond that f64 does
//! not hold every integer), `bool` becomes 0 and 1. Read against an op's table
//! ([`read_npz_for`]), the element kind ([`ElementKind`]) decides what is accepted: a
//! `bool` array only for a mask tensor; float and integer arrays for every tensor (an
//! integer array for a real tensor is exact data like any other). Any other dtype
//! (complex, strings, objects, float16) is an error naming the array. A C-order float64
//! array is read straight into the buffer the op then borrows: no copy beyond the one
//! from the file into memory (Fortran order, float32, integers and bools cost one
//! conversion pass each).
//!
//! Writing produces uncompressed arrays in C order, one per name, each written from
//! the op's own buffer (no staging copy), to a temporary file in the same directory that
//! is renamed into place only when complete. Arrays are `float64`, except that
//! [`write_results`] writes the results whose table kind is integer or mask as `int64`
//! (each value checked to be an integer of magnitude ≤ 2^53 first; a copy per such
//! result).
//!
//! Durability: the rename makes a write atomic. A reader (or a crashed or killed
//! `liga-ref`) never sees a partial file under the final name: the file is either the
//! old one or the complete new one. By default the data is NOT synced to the disk
//! ([`Durability::Atomic`]): after a power failure or an OS crash the file may be
//! missing or, on some file systems, empty. [`Durability::Synced`] (`liga-ref run
//! --sync`) calls `fsync` on the file before the rename and on the directory after it,
//! which waits for the device to write the data (README, benchmark table); it is not
//! the default because results can always be recomputed.

use std::fs::File;
use std::io::{BufReader, BufWriter, Write};
use std::path::Path;

use ndarray::{ArrayD, IxDyn, OwnedRepr};
use ndarray_npy::{NpzReader, NpzWriter, ReadNpzError, ReadableElement};

use crate::gradcheck::unravel;
use crate::registry::{ElementKind, TensorDoc};
use crate::tensor::TensorMap;
use crate::{Error, Result};

/// The largest integer magnitude below which f64 holds every integer: 2^53.
pub const MAX_EXACT_INTEGER: u64 = 1 << 53;

/// The element type an array had in the file.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum StoredAs {
    Float,
    Integer,
    Bool,
}

/// Opens an `.npz` archive (reads its directory only).
pub(crate) fn open_npz(path: &Path) -> Result<NpzReader<BufReader<File>>> {
    let file = File::open(path)
        .map(BufReader::new)
        .map_err(|e| Error::io(path, e))?;
    NpzReader::new(file).map_err(|e| Error::format(path, format!("not a valid .npz archive: {e}")))
}

/// The names of the arrays of an `.npz` file, in archive order, without reading them.
pub fn names(path: &Path) -> Result<Vec<String>> {
    open_npz(path)?
        .names()
        .map_err(|e| Error::format(path, e.to_string()))
}

/// Reads every array of an `.npz` file (any float, integer or bool dtype; see the
/// module doc), with no table to check element kinds against.
pub fn read_npz(path: &Path) -> Result<TensorMap> {
    Ok(read_stored(path)?
        .into_iter()
        .map(|(name, array, _)| (name, array))
        .collect())
}

/// Reads every array of an `.npz` file of inputs for the op whose tensors are `tensors`:
/// like [`read_npz`], and a `bool` array is accepted only for a tensor the table calls a
/// mask. Names the table does not have are read as they are (the op rejects them).
pub fn read_npz_for(path: &Path, tensors: &[TensorDoc]) -> Result<TensorMap> {
    let mut map = TensorMap::new();
    for (name, array, stored) in read_stored(path)? {
        let kind = tensors.iter().find(|t| t.name == name).map(|t| t.kind);
        if stored == StoredAs::Bool && kind.is_some_and(|k| k != ElementKind::Mask) {
            return Err(Error::format(
                path,
                format!(
                    "array `{name}`: dtype bool, but `{name}` is a {} tensor (bool is accepted for masks only)",
                    kind.map_or("real", ElementKind::label)
                ),
            ));
        }
        map.insert(name, array);
    }
    Ok(map)
}

/// Reads an array of element type `T`, or `None` if the array has another dtype.
fn read_as<T: ReadableElement>(
    reader: &mut NpzReader<BufReader<File>>,
    name: &str,
    path: &Path,
) -> Result<Option<ArrayD<T>>> {
    match reader.by_name::<OwnedRepr<T>, IxDyn>(name) {
        Ok(a) => Ok(Some(a)),
        Err(ReadNpzError::Npy(ndarray_npy::ReadNpyError::WrongDescriptor(_))) => Ok(None),
        Err(e) => Err(Error::format(path, format!("array `{name}`: {e}"))),
    }
}

/// Widens an integer array to f64, exactly: errors at the first element beyond ±2^53.
fn integers_to_f64<T: Copy + Into<i128>>(
    a: ArrayD<T>,
    name: &str,
    path: &Path,
) -> Result<ArrayD<f64>> {
    let limit = i128::from(MAX_EXACT_INTEGER);
    if let Some((flat, x)) = a
        .iter()
        .map(|&x| x.into())
        .enumerate()
        .find(|&(_, x)| x.abs() > limit)
    {
        return Err(Error::format(
            path,
            format!(
                "array `{name}`: integer {x} at index {:?} is beyond ±2^53, where float64 stops holding every integer",
                unravel(flat, a.shape())
            ),
        ));
    }
    Ok(a.mapv(|x| x.into() as f64))
}

/// Reads every array with the type it had in the file.
fn read_stored(path: &Path) -> Result<Vec<(String, ArrayD<f64>, StoredAs)>> {
    let mut reader = open_npz(path)?;
    let names = reader
        .names()
        .map_err(|e| Error::format(path, e.to_string()))?;
    let mut arrays = Vec::with_capacity(names.len());
    for name in names {
        let (array, stored) = read_one(&mut reader, &name, path)?;
        // C order (what NumPy writes by default) is kept as read; Fortran order is
        // rewritten once, since every op indexes row-major memory.
        let array = if array.is_standard_layout() {
            array
        } else {
            array.as_standard_layout().into_owned()
        };
        arrays.push((name, array, stored));
    }
    Ok(arrays)
}

/// The NumPy name of an `.npy` type descriptor (as `py_literal` prints it, quotes
/// included or not) that [`read_one`] reads, either byte order; `None` for any other.
pub(crate) fn dtype_of_descr(descr: &str) -> Option<&'static str> {
    let d = descr.trim_matches('\'');
    let d = d.strip_prefix(['<', '>', '|', '=']).unwrap_or(d);
    Some(match d {
        "f8" => "float64",
        "f4" => "float32",
        "i8" => "int64",
        "u8" => "uint64",
        "i4" => "int32",
        "u4" => "uint32",
        "i2" => "int16",
        "u2" => "uint16",
        "i1" => "int8",
        "u1" => "uint8",
        "b1" => "bool",
        _ => return None,
    })
}

/// Reads one array as f64, trying float64 first (the common case, read without a
/// conversion), then float32, the integer widths and bool.
pub(crate) fn read_one(
    reader: &mut NpzReader<BufReader<File>>,
    name: &str,
    path: &Path,
) -> Result<(ArrayD<f64>, StoredAs)> {
    use StoredAs::{Bool, Float, Integer};
    if let Some(a) = read_as::<f64>(reader, name, path)? {
        return Ok((a, Float));
    }
    if let Some(a) = read_as::<f32>(reader, name, path)? {
        return Ok((a.mapv(f64::from), Float));
    }
    if let Some(a) = read_as::<i64>(reader, name, path)? {
        return Ok((integers_to_f64(a, name, path)?, Integer));
    }
    if let Some(a) = read_as::<u64>(reader, name, path)? {
        return Ok((integers_to_f64(a, name, path)?, Integer));
    }
    if let Some(a) = read_as::<i32>(reader, name, path)? {
        return Ok((a.mapv(f64::from), Integer));
    }
    if let Some(a) = read_as::<u32>(reader, name, path)? {
        return Ok((a.mapv(f64::from), Integer));
    }
    if let Some(a) = read_as::<i16>(reader, name, path)? {
        return Ok((a.mapv(f64::from), Integer));
    }
    if let Some(a) = read_as::<u16>(reader, name, path)? {
        return Ok((a.mapv(f64::from), Integer));
    }
    if let Some(a) = read_as::<i8>(reader, name, path)? {
        return Ok((a.mapv(f64::from), Integer));
    }
    if let Some(a) = read_as::<u8>(reader, name, path)? {
        return Ok((a.mapv(f64::from), Integer));
    }
    if let Some(a) = read_as::<bool>(reader, name, path)? {
        return Ok((a.mapv(|b| if b { 1.0 } else { 0.0 }), Bool));
    }
    Err(Error::format(
        path,
        format!("array `{name}`: expected dtype float64, float32, an integer type or bool"),
    ))
}

/// What a write promises once it returns `Ok` (see the module doc).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Durability {
    /// Atomic rename into place; the data is left to the OS to write back.
    Atomic,
    /// Atomic rename, with the file synced before and the directory after it.
    Synced,
}

/// Writes `tensors` as an uncompressed `.npz` (float64, C order), atomically, not
/// synced ([`Durability::Atomic`]).
pub fn write_npz(path: &Path, tensors: &TensorMap) -> Result<()> {
    write_arrays(
        path,
        tensors.iter().map(|(k, v)| (k.as_str(), v)),
        Durability::Atomic,
    )
}

/// Writes the named arrays, in the order given, as an uncompressed `.npz` (float64,
/// C order), atomically, with the given durability. Arrays are written from their own
/// memory when in standard layout (the case for every op result).
pub fn write_arrays<'a>(
    path: &Path,
    arrays: impl IntoIterator<Item = (&'a str, &'a ArrayD<f64>)>,
    durability: Durability,
) -> Result<()> {
    write_kinds(
        path,
        arrays
            .into_iter()
            .map(|(name, a)| (name, a, ElementKind::Real)),
        durability,
    )
}

/// Writes an op's results like [`write_arrays`], each by its kind in the op's table
/// `tensors`: integer and mask results as `int64`, the rest (and names the table does
/// not have) as `float64`. An integer or mask result holding a value that is not an
/// integer of magnitude ≤ 2^53 is an error naming it (and nothing is written).
pub fn write_results<'a>(
    path: &Path,
    tensors: &[TensorDoc],
    arrays: impl IntoIterator<Item = (&'a str, &'a ArrayD<f64>)>,
    durability: Durability,
) -> Result<()> {
    let kind_of = |name: &str| {
        tensors
            .iter()
            .find(|t| t.name == name)
            .map_or(ElementKind::Real, |t| t.kind)
    };
    write_kinds(
        path,
        arrays.into_iter().map(|(name, a)| (name, a, kind_of(name))),
        durability,
    )
}

/// The int64 copy of an integer-valued result, or an error at its first element that
/// is not an integer of magnitude ≤ 2^53.
fn to_int64(name: &str, a: &ArrayD<f64>) -> Result<ArrayD<i64>> {
    let limit = MAX_EXACT_INTEGER as f64;
    if let Some((flat, &x)) = a
        .iter()
        .enumerate()
        .find(|&(_, &x)| !(x.fract() == 0.0 && x.abs() <= limit))
    {
        return Err(Error::param(
            name,
            format!(
                "an integer result, holds {x} at index {:?} (not an integer of magnitude <= 2^53)",
                unravel(flat, a.shape())
            ),
        ));
    }
    Ok(a.mapv(|x| x as i64))
}

fn write_kinds<'a>(
    path: &Path,
    arrays: impl IntoIterator<Item = (&'a str, &'a ArrayD<f64>, ElementKind)>,
    durability: Durability,
) -> Result<()> {
    let file_name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .ok_or_else(|| Error::param("out", format!("{} is not a file path", path.display())))?;
    let tmp = path.with_file_name(format!(".{file_name}.tmp-{}", std::process::id()));
    let result = (|| -> Result<()> {
        let file = File::create(&tmp).map_err(|e| Error::io(&tmp, e))?;
        let mut writer = NpzWriter::new(BufWriter::new(file));
        for (name, array, kind) in arrays {
            let written = if kind.is_integral() {
                writer.add_array(name, &to_int64(name, array)?)
            } else {
                writer.add_array(name, array)
            };
            written.map_err(|e| Error::format(&tmp, format!("writing `{name}`: {e}")))?;
        }
        let mut buffered = writer
            .finish()
            .map_err(|e| Error::format(&tmp, e.to_string()))?;
        buffered.flush().map_err(|e| Error::io(&tmp, e))?;
        let file = buffered
            .into_inner()
            .map_err(|e| Error::io(&tmp, e.into_error()))?;
        if durability == Durability::Synced {
            file.sync_all().map_err(|e| Error::io(&tmp, e))?;
        }
        Ok(())
    })();
    if let Err(e) = result {
        let _ = std::fs::remove_file(&tmp);
        return Err(e);
    }
    std::fs::rename(&tmp, path).map_err(|e| Error::io(path, e))?;
    if durability == Durability::Synced {
        let dir = match path.parent() {
            Some(d) if !d.as_os_str().is_empty() => d,
            _ => Path::new("."),
        };
        File::open(dir)
            .and_then(|d| d.sync_all())
            .map_err(|e| Error::io(dir, e))?;
    }
    Ok(())
}
