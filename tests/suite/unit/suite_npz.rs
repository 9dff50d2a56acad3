//! Unit tests of `liga_ref::suite::npz` (src/suite/npz.rs).

use liga_ref::suite::npz::*;
use std::fs::File;
use std::path::Path;

use liga_ref::registry::TensorDoc;
use ndarray::ArrayD;
use ndarray_npy::WritableElement;
use ndarray_npy::{NpzReader, NpzWriter};

fn scratch(name: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("liga-ref-npz-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

fn write_one<T: WritableElement>(path: &Path, name: &str, a: &ArrayD<T>) {
    let mut w = NpzWriter::new(File::create(path).unwrap());
    w.add_array(name, a).unwrap();
    w.finish().unwrap();
}

const TABLE: &[TensorDoc] = &[
    TensorDoc::fixed_input("weights", "(N)", "real"),
    TensorDoc::fixed_input("labels", "(N)", "integer").integer(),
    TensorDoc::fixed_input("fg_mask", "(N)", "mask").mask(),
    TensorDoc::output("count", "()", "integer").integer(),
    TensorDoc::output("loss", "()", "real"),
];

#[test]
fn integer_arrays_are_read_exactly_up_to_two_to_the_53() {
    let path = scratch("ints.npz");
    let big = 1i64 << 53;
    let a = ArrayD::from_shape_vec(vec![3], vec![-big, 0, big]).unwrap();
    write_one(&path, "labels", &a);
    let m = read_npz_for(&path, TABLE).unwrap();
    assert_eq!(
        m["labels"].as_slice().unwrap(),
        &[-(big as f64), 0.0, big as f64]
    );
    // An integer array for a real tensor is accepted too.
    write_one(&path, "weights", &ArrayD::from_elem(vec![2], 3u8));
    assert_eq!(read_npz_for(&path, TABLE).unwrap()["weights"][[1]], 3.0);
    // One past 2^53 is refused, naming the array and the index.
    let a = ArrayD::from_shape_vec(vec![2], vec![1, big + 1]).unwrap();
    write_one(&path, "labels", &a);
    let e = read_npz_for(&path, TABLE).unwrap_err().to_string();
    assert!(
        e.contains("`labels`") && e.contains("[1]") && e.contains("2^53"),
        "{e}"
    );
    let a = ArrayD::from_elem(vec![1], u64::MAX);
    write_one(&path, "labels", &a);
    assert!(read_npz(&path).is_err());
}

#[test]
fn bool_arrays_are_read_for_masks_only() {
    let path = scratch("bools.npz");
    let a = ArrayD::from_shape_vec(vec![3], vec![true, false, true]).unwrap();
    write_one(&path, "fg_mask", &a);
    let m = read_npz_for(&path, TABLE).unwrap();
    assert_eq!(m["fg_mask"].as_slice().unwrap(), &[1.0, 0.0, 1.0]);
    write_one(&path, "weights", &a);
    let e = read_npz_for(&path, TABLE).unwrap_err().to_string();
    assert!(e.contains("`weights`") && e.contains("masks only"), "{e}");
    // Without a table, bool is read like any 0/1 data.
    assert_eq!(read_npz(&path).unwrap()["weights"][[0]], 1.0);
}

#[test]
fn integer_results_are_written_as_int64() {
    let path = scratch("results.npz");
    let count = ArrayD::from_elem(vec![], 7.0);
    let loss = ArrayD::from_elem(vec![], 0.25);
    let arrays = [("count", &count), ("loss", &loss)];
    write_results(&path, TABLE, arrays, Durability::Atomic).unwrap();
    let mut r = NpzReader::new(File::open(&path).unwrap()).unwrap();
    let c: ArrayD<i64> = r.by_name("count").unwrap();
    let l: ArrayD<f64> = r.by_name("loss").unwrap();
    assert_eq!((c[[]], l[[]]), (7, 0.25));
    // Read back as f64 by the ordinary reader.
    assert_eq!(read_npz(&path).unwrap()["count"][[]], 7.0);
    // A non-integer in an integer result is an error, and nothing is written.
    let other = scratch("results-bad.npz");
    let half = ArrayD::from_elem(vec![], 7.5);
    let e = write_results(&other, TABLE, [("count", &half)], Durability::Atomic)
        .unwrap_err()
        .to_string();
    assert!(e.contains("count") && e.contains("7.5"), "{e}");
    assert!(!other.exists());
}
