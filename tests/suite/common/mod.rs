//! Helpers shared by the float32 test files (`tests/suite/float32*.rs`): the committed
//! fixtures, float32 rounding of a tensor map, a case's float32 judgement, and running
//! the `liga-ref` binary. Each test file uses a subset, hence `dead_code` is allowed.
#![allow(dead_code)]

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use liga_ref::fixtures::Case;
use liga_ref::float32::F32Judgement;
use liga_ref::tensor::TensorMap;

/// The committed golden suite.
pub fn committed() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures")
}

/// Every value rounded to the nearest float32 (as f64).
pub fn to_f32(map: &TensorMap) -> TensorMap {
    map.iter()
        .map(|(k, v)| (k.clone(), v.mapv(|x| x as f32 as f64)))
        .collect()
}

/// The float32 judgement a fixture case carries (`f32_tolerance`, `f32_unstable`).
pub fn judgement_of(case: &Case) -> F32Judgement {
    let shapes: BTreeMap<String, Vec<usize>> = case
        .outputs
        .iter()
        .chain(case.gradients.iter())
        .map(|(k, t)| (k.clone(), t.shape.clone()))
        .collect();
    F32Judgement::from_json(
        case.f32_tolerance.as_ref().expect("a modelled op"),
        &case.f32_unstable,
        &shapes,
        "case",
    )
    .unwrap()
}

/// Runs the `liga-ref` binary in the repository.
pub fn cli(args: &[&str]) -> std::process::Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_liga-ref"))
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .args(args)
        .output()
        .expect("the binary runs")
}

/// A run's stdout and stderr, for messages.
pub fn text(o: &std::process::Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}
