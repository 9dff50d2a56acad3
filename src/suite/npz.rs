//! NumPy `.npz` files for `liga-ref run` and `compare`, as written by `numpy.savez` or
//! `numpy.savez_compressed`.
//!
//! Reading accepts `float64` and `float32` arrays (float32 is widened to f64, which is
//! exact), C or Fortran order, any rank. Any other dtype is an error naming the array.
//! A C-order float64 array is read straight into the buffer the op then borrows: no
//! copy beyond the one from the file into memory (Fortran order and float32 cost one
//! conversion pass each).
//!
//! Writing produces uncompressed `float64` arrays in C order, one per name, each
//! written from the op's own buffer (no staging copy), to a temporary file in the same
//! directory that is renamed into place only when complete.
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
use ndarray_npy::{NpzReader, NpzWriter, ReadNpzError};

use crate::tensor::TensorMap;
use crate::{Error, Result};

/// Opens an `.npz` archive (reads its directory only).
fn open_npz(path: &Path) -> Result<NpzReader<BufReader<File>>> {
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

/// Reads every array of an `.npz` file.
pub fn read_npz(path: &Path) -> Result<TensorMap> {
    let mut reader = open_npz(path)?;
    let names = reader
        .names()
        .map_err(|e| Error::format(path, e.to_string()))?;
    let mut map = TensorMap::new();
    for name in names {
        let array: ArrayD<f64> = match reader.by_name::<OwnedRepr<f64>, IxDyn>(&name) {
            Ok(a) => a,
            Err(ReadNpzError::Npy(ndarray_npy::ReadNpyError::WrongDescriptor(_))) => {
                let a: ArrayD<f32> = reader.by_name(&name).map_err(|e| {
                    Error::format(
                        path,
                        format!("array `{name}`: expected dtype float64 or float32 ({e})"),
                    )
                })?;
                a.mapv(f64::from)
            }
            Err(e) => return Err(Error::format(path, format!("array `{name}`: {e}"))),
        };
        // C order (what NumPy writes by default) is kept as read; Fortran order is
        // rewritten once, since every op indexes row-major memory.
        let array = if array.is_standard_layout() {
            array
        } else {
            array.as_standard_layout().into_owned()
        };
        map.insert(name, array);
    }
    Ok(map)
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
    let file_name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .ok_or_else(|| Error::param("out", format!("{} is not a file path", path.display())))?;
    let tmp = path.with_file_name(format!(".{file_name}.tmp-{}", std::process::id()));
    let result = (|| -> Result<()> {
        let file = File::create(&tmp).map_err(|e| Error::io(&tmp, e))?;
        let mut writer = NpzWriter::new(BufWriter::new(file));
        for (name, array) in arrays {
            writer
                .add_array(name, array)
                .map_err(|e| Error::format(&tmp, format!("writing `{name}`: {e}")))?;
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
