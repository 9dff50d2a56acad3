//! A downstream-style check of another plane sweep (Eq. 1) against the oracle, with the
//! conformance harness (`liga_ref::conformance`):
//!
//! * `reordered` — an "optimised" variant written independently of the crate's code
//!   path: it computes each sample's column once per (sample, level, column) and then
//!   sweeps every channel and row (a different loop order from the oracle, which
//!   sweeps channels outermost), and accumulates the backward in that order too;
//! * `drops_left_partial_tap` — a deliberately broken variant: under zero padding it
//!   reads 0 for every column `x < 0`, losing the partial value `λ · F_R[0]` that
//!   `grid_sample(padding_mode="zeros")` gives for `x ∈ (−1, 0)` (the CUDA kernel's
//!   rule leaking into the paper profile).
//!
//! `cargo run --release --example conformance_plane_sweep` checks both against the
//! golden cases and 500 random cases; `tests/suite/conformance.rs` asserts the outcome (the
//! good one passes, the broken one is caught, shrunk to a 1 × 1 sample).

use ndarray::{Array4, Array5, ArrayView1, ArrayView4, ArrayView5};

use liga_ref::plane_sweep::{BorderRule, PlaneSweepParams};
use liga_ref::tensor::TensorMap;
use liga_ref::{Error, Result};

/// Which variant to run.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Variant {
    /// Correct, loops reordered.
    Reordered,
    /// Broken at the left border under zero padding.
    DropsLeftPartialTap,
}

/// The taps `(column, weight)` of a sample at column `x` in a row of `width`.
fn taps(x: f64, width: usize, border: BorderRule, variant: Variant) -> Vec<(usize, f64)> {
    let last = width as f64 - 1.0;
    let x0 = x.floor();
    let lambda = x - x0;
    match border {
        BorderRule::UpstreamCuda => {
            if !(x >= 0.0 && x <= last) {
                return Vec::new();
            }
            let i0 = x0 as usize;
            let i1 = (i0 + 1).min(width - 1);
            vec![(i0, 1.0 - lambda), (i1, lambda)]
        }
        BorderRule::ZerosPadding => {
            if variant == Variant::DropsLeftPartialTap && x < 0.0 {
                return Vec::new();
            }
            let mut t = Vec::new();
            if x0 >= 0.0 && x0 <= last {
                t.push((x0 as usize, 1.0 - lambda));
            }
            if x0 + 1.0 >= 0.0 && x0 + 1.0 <= last {
                t.push(((x0 + 1.0) as usize, lambda));
            }
            t
        }
    }
}

fn get<'a>(inputs: &'a TensorMap, name: &str) -> Result<&'a ndarray::ArrayD<f64>> {
    inputs.get(name).ok_or_else(|| Error::MissingTensor {
        name: name.into(),
        file: "inputs".into(),
    })
}

fn dims<'a, D: ndarray::Dimension>(
    a: &'a ndarray::ArrayD<f64>,
    name: &str,
) -> Result<ndarray::ArrayView<'a, f64, D>> {
    a.view()
        .into_dimensionality::<D>()
        .map_err(|_| Error::shape(name, "a different rank", a.shape()))
}

/// The variant's `volume` (and, with `d_volume`, its `d_feat_left`, `d_feat_right`).
pub fn plane_sweep(
    variant: Variant,
    params: &serde_json::Value,
    inputs: &TensorMap,
) -> Result<TensorMap> {
    let p: PlaneSweepParams = serde_json::from_value(params.clone())
        .map_err(|e| Error::param("parameters", e.to_string()))?;
    let left: ArrayView4<f64> = dims(get(inputs, "feat_left")?, "feat_left")?;
    let right: ArrayView4<f64> = dims(get(inputs, "feat_right")?, "feat_right")?;
    let fl: ArrayView1<f64> = dims(get(inputs, "focal_baseline")?, "focal_baseline")?;
    let (n_batch, channels, height, width) = left.dim();
    let k = p.subsample;
    let (levels, h_out, w_out) = (p.depth_bins.count, height / k, width / k);
    let mut volume = Array5::<f64>::zeros((n_batch, 2 * channels, levels, h_out, w_out));
    let d_volume: Option<ArrayView5<f64>> = match inputs.get("d_volume") {
        Some(g) => Some(dims(g, "d_volume")?),
        None => None,
    };
    let mut d_left = Array4::<f64>::zeros(left.dim());
    let mut d_right = Array4::<f64>::zeros(right.dim());
    for n in 0..n_batch {
        for level in 0..levels {
            let disparity = fl[n] / (p.depth_bins.depth(level) * p.feature_stride);
            for u in 0..w_out {
                let x = (k * u) as f64 - disparity;
                let t = taps(x, width, p.border, variant);
                for c in 0..channels {
                    for v in 0..h_out {
                        let row = k * v;
                        volume[[n, c, level, v, u]] = left[[n, c, row, k * u]];
                        let mut sample = 0.0;
                        for &(col, weight) in &t {
                            sample += weight * right[[n, c, row, col]];
                        }
                        volume[[n, channels + c, level, v, u]] = sample;
                        if let Some(g) = &d_volume {
                            d_left[[n, c, row, k * u]] += g[[n, c, level, v, u]];
                            for &(col, weight) in &t {
                                d_right[[n, c, row, col]] +=
                                    weight * g[[n, channels + c, level, v, u]];
                            }
                        }
                    }
                }
            }
        }
    }
    let mut out = TensorMap::new();
    out.insert("volume".into(), volume.into_dyn());
    if d_volume.is_some() {
        out.insert("d_feat_left".into(), d_left.into_dyn());
        out.insert("d_feat_right".into(), d_right.into_dyn());
    }
    Ok(out)
}

#[allow(dead_code)]
fn main() {
    use liga_ref::conformance::strategies::{differential, for_op};
    use liga_ref::conformance::{check_golden, render_reports, CheckOptions};
    use proptest::test_runner::{Config, TestCaseError, TestRunner};

    let op = liga_ref::registry::by_name("plane-sweep").expect("registered");
    for variant in [Variant::Reordered, Variant::DropsLeftPartialTap] {
        println!("== {variant:?}: golden cases");
        let report = check_golden("plane-sweep", &CheckOptions::default(), |case| {
            plane_sweep(variant, &case.params, &case.inputs_with_cotangents())
        })
        .expect("golden cases");
        print!("{}", render_reports(&[report]));
        println!("== {variant:?}: 500 random cases");
        let mut runner = TestRunner::new(Config {
            cases: 500,
            failure_persistence: None,
            ..Config::default()
        });
        let strategy = for_op("plane-sweep").expect("plane-sweep has a strategy");
        let result = runner.run(&strategy, |case| {
            differential(op, &case, |c| plane_sweep(variant, &c.params, &c.inputs))
                .map_err(TestCaseError::fail)
        });
        match result {
            Ok(()) => println!("all passed"),
            Err(e) => println!("caught: {e}"),
        }
    }
}
