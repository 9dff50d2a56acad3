//! Golden cases for the depth metrics of supp. Table 4 (`fixtures/depth_metrics.json`).
//!
//! One image of 4 × 8 pixels with three boxes: box 1 has 6 valid pixels (counted by
//! both profiles), box 2 exactly 5 (counted by the paper's "less than 5 ignored", not by
//! upstream's "<= 5 skipped"), box 3 has 4 (skipped by both); errors include exactly
//! 0.8 m and 1.6 m (not above their thresholds) and even counts for the median rules.

use ndarray::Array3;

use crate::cases::{build_fixture, case_rng, CaseSpec};
use crate::depth_metrics::op::{DepthMetricsOp, TOLERANCE};
use crate::depth_metrics::DepthMetricsParams;
use crate::fixtures::FixtureFile;
use crate::profile::Profile;
use crate::tensor::{to_dyn, TensorMap};
use crate::Result;

/// Every flag used in `depth_metrics.json`, defined once.
pub const NOTES: &[(&str, &str)] = &[
    ("paper_profile", "Median of an even count is the mean of the two middle values; boxes need >= 5 valid pixels."),
    ("upstream_profile", "Median of an even count is the lower middle value (torch.median); boxes need >= 6 valid pixels (<= 5 skipped)."),
    ("box_count_boundary", "Boxes with exactly 4, 5 and 6 valid pixels."),
    ("even_count", "Some medians are over an even number of values."),
    ("threshold_exact", "Some errors equal 0.8 m or 1.6 m exactly in f64: not counted as above (strict >)."),
    ("invalid_pixels", "Some pixels have d* = 0, valid_min or valid_max: excluded everywhere."),
    ("empty_sample", "A sample with no valid pixel: its statistics are 0 with count 0."),
    ("batch", "N = 2: per-box means pool the counted boxes of both samples."),
];

/// The 4 × 8 image: `(pred, gt, box_id)`, row-major.
fn image(rng: &mut crate::rng::SeededRng) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
    let mut pred = Vec::new();
    let mut gt = Vec::new();
    let mut ids = Vec::new();
    for v in 0..4 {
        for u in 0..8 {
            let d = 2.5 + 55.0 * rng.uniform01();
            let e = rng.uniform(-2.0, 2.0);
            // Box layout: columns 0-1 rows 0-2 -> box 1 (6 px); columns 2-3 rows 0-2 with
            // (2, 3) background -> box 2 (5 px); columns 4-5 rows 0-1 -> box 3 (4 px).
            let id = match (v, u) {
                (0..=2, 0..=1) => 1.0,
                (0..=2, 2..=3) if (v, u) != (2, 3) => 2.0,
                (0..=1, 4..=5) => 3.0,
                _ => 0.0,
            };
            pred.push(d + e);
            gt.push(d);
            ids.push(id);
        }
    }
    // Exact threshold errors (|1.3 - 2.1| == 0.8, |3.7 - 2.1| == 1.6 in f64), in box 1.
    gt[0] = 2.1;
    pred[0] = 1.3;
    gt[1] = 2.1;
    pred[1] = 3.7;
    // Invalid background pixels (28 valid pixels remain: an even count).
    gt[3 * 8 + 7] = 0.0;
    gt[3 * 8 + 4] = 0.0;
    gt[3 * 8 + 6] = 2.0;
    gt[3 * 8 + 5] = 59.6;
    (pred, gt, ids)
}

fn spec(
    name: &'static str,
    comment: &str,
    flags: &[&'static str],
    group: &'static str,
    params: DepthMetricsParams,
    n: usize,
) -> CaseSpec {
    let mut rng = case_rng(name);
    let mut pred = Vec::new();
    let mut gt = Vec::new();
    let mut ids = Vec::new();
    for s in 0..n {
        let (p, g, b) = image(&mut rng);
        pred.extend(p);
        ids.extend(b);
        if s == 1 {
            // The second sample has no valid pixel.
            gt.extend(g.iter().map(|_| 0.0));
        } else {
            gt.extend(g);
        }
    }
    let t = |v: Vec<f64>| to_dyn(Array3::from_shape_vec((n, 4, 8), v).expect("shape"));
    let mut inputs = TensorMap::new();
    inputs.insert("depth_pred".into(), t(pred));
    inputs.insert("depth_gt".into(), t(gt));
    inputs.insert("box_id".into(), t(ids));
    CaseSpec {
        name,
        comment: comment.to_string(),
        flags: flags.to_vec(),
        group,
        profile: params.profile,
        params: serde_json::to_value(params).expect("params serialize"),
        inputs,
    }
}

/// One image, paper rules.
pub fn three_boxes_paper() -> CaseSpec {
    spec(
        "three_boxes_paper",
        "boxes with 6, 5 and 4 valid pixels; exact 0.8 / 1.6 m errors",
        &[
            "paper_profile",
            "box_count_boundary",
            "even_count",
            "threshold_exact",
            "invalid_pixels",
        ],
        "paper",
        DepthMetricsParams::for_profile(Profile::Paper),
        1,
    )
}

/// One image, upstream rules.
pub fn three_boxes_upstream() -> CaseSpec {
    spec(
        "three_boxes_upstream",
        "boxes with 6, 5 and 4 valid pixels; exact 0.8 / 1.6 m errors",
        &[
            "upstream_profile",
            "box_count_boundary",
            "even_count",
            "threshold_exact",
            "invalid_pixels",
        ],
        "upstream",
        DepthMetricsParams::for_profile(Profile::Upstream),
        1,
    )
}

/// Two images, the second without a valid pixel, upstream rules.
pub fn with_empty_sample_upstream() -> CaseSpec {
    spec(
        "with_empty_sample_upstream",
        "N = 2; sample 1 has no valid pixel",
        &[
            "upstream_profile",
            "box_count_boundary",
            "even_count",
            "threshold_exact",
            "invalid_pixels",
            "empty_sample",
            "batch",
        ],
        "upstream",
        DepthMetricsParams::for_profile(Profile::Upstream),
        2,
    )
}

/// Every case, in file order.
pub fn all_cases() -> Vec<CaseSpec> {
    vec![
        three_boxes_paper(),
        three_boxes_upstream(),
        with_empty_sample_upstream(),
    ]
}

/// `fixtures/depth_metrics.json`.
pub fn fixture() -> Result<FixtureFile> {
    build_fixture(&DepthMetricsOp, NOTES, TOLERANCE, TOLERANCE, all_cases())
}
