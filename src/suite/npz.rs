//! NumPy `.npz` files for `liga-ref run` and `compare`, as written by `numpy.savez` or
//! `numpy.savez_compressed`.
//!
//! Reading accepts `float64` and `float32` arrays (float32 is widened to f64, which is
//! exact), C or Fortran order, any rank. Any other dtype is an error naming the array.
//! Writing produces uncompressed `float64` arrays in C order, one per name, written to
//! a temporary file that is renamed into place only when complete.

use std::fs::File;
use std::io::{BufReader, BufWriter, Write};
use std::path::Path;

use ndarray::ArrayD;
use ndarray_npy::{NpzReader, NpzWriter, ReadNpzError};

use crate::tensor::TensorMap;
use crate::{Error, Result};

/// Reads every array of an `.npz` file.
pub fn read_npz(path: &Path) -> Result<TensorMap> {
    let open = || {
        File::open(path)
            .map(BufReader::new)
            .map_err(|e| Error::io(path, e))
    };
    let mut reader = NpzReader::new(open()?)
        .map_err(|e| Error::format(path, format!("not a valid .npz archive: {e}")))?;
    let names = reader
        .names()
        .map_err(|e| Error::format(path, e.to_string()))?;
    let mut map = TensorMap::new();
    for name in names {
        let array: ArrayD<f64> =
            match reader.by_name::<ndarray::OwnedRepr<f64>, ndarray::IxDyn>(&name) {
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
        map.insert(name, array.as_standard_layout().into_owned());
    }
    Ok(map)
}

/// Writes `tensors` as an uncompressed `.npz` (float64, C order), atomically.
pub fn write_npz(path: &Path, tensors: &TensorMap) -> Result<()> {
    let file_name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .ok_or_else(|| Error::param("out", format!("{} is not a file path", path.display())))?;
    let tmp = path.with_file_name(format!(".{file_name}.tmp-{}", std::process::id()));
    let result = (|| -> Result<()> {
        let file = File::create(&tmp).map_err(|e| Error::io(&tmp, e))?;
        let mut writer = NpzWriter::new(BufWriter::new(file));
        for (name, array) in tensors {
            writer
                .add_array(name.as_str(), array)
                .map_err(|e| Error::format(&tmp, format!("writing `{name}`: {e}")))?;
        }
        let mut buffered = writer
            .finish()
            .map_err(|e| Error::format(&tmp, e.to_string()))?;
        buffered.flush().map_err(|e| Error::io(&tmp, e))?;
        let file = buffered
            .into_inner()
            .map_err(|e| Error::io(&tmp, e.into_error()))?;
        file.sync_all().map_err(|e| Error::io(&tmp, e))?;
        Ok(())
    })();
    if let Err(e) = result {
        let _ = std::fs::remove_file(&tmp);
        return Err(e);
    }
    std::fs::rename(&tmp, path).map_err(|e| Error::io(path, e))
}
