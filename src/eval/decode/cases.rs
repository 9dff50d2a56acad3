//! Golden cases for the decoding (`fixtures/decode_detections.json`).

use ndarray::Array2;

use super::op::{add_cotangents, random_inputs, DecodeDetectionsOp, GRADIENT_TOLERANCE, TOLERANCE};
use crate::boxes::{boxes_to_rows, Box3d};
use crate::cases::{build_fixture, case_rng, CaseSpec};
use crate::eval::decode::{DecodeParams, UPSTREAM_DIR_OFFSET};
use crate::fixtures::FixtureFile;
use crate::profile::Profile;
use crate::tensor::{to_dyn, TensorMap};
use crate::Result;

use core::f64::consts::{FRAC_PI_4, PI};

/// Every flag used in `fixtures/decode_detections.json`, defined once.
pub const NOTES: &[(&str, &str)] = &[
    ("paper_profile", "Paper profile: camera-frame Eq. S1, offset pi/4, heading wrapped to [-pi, pi)."),
    ("upstream_profile", "Upstream profile: LiDAR-frame Eq. S1, offset 0.78539, heading left in [0.78539, 0.78539 + 2 pi)."),
    ("generic", "Random anchors, codes and logits."),
    ("bin_boundary", "Decoded headings exactly at theta_0 + k pi (limit_period puts them at r = 0, the lower end) or 1e-12 below."),
    ("nondifferentiable", "A heading sits on a jump of the direction fix: the heading is discontinuous there; both one-sided derivatives are 1, and 1 is returned (spec/evaluation.md)."),
    ("dir_tie", "Equal direction logits: the lowest bin is taken (upstream's CUDA argmax leaves ties unspecified)."),
    ("extreme_logits", "Class logits of +-800 and 0: sigmoid exactly 1, 0 and 0.5."),
];

fn profile_flag(p: Profile) -> &'static str {
    match p {
        Profile::Paper => "paper_profile",
        Profile::Upstream => "upstream_profile",
    }
}

fn spec(
    name: &'static str,
    comment: &str,
    flags: &[&'static str],
    profile: Profile,
    mut inputs: TensorMap,
) -> CaseSpec {
    let n = inputs["anchors"].shape()[0];
    let c = inputs["cls_logits"].shape()[1];
    add_cotangents(&mut case_rng(name), &mut inputs, n, c);
    let mut all = vec![profile_flag(profile)];
    all.extend_from_slice(flags);
    CaseSpec {
        name,
        comment: comment.to_string(),
        flags: all,
        group: profile.name(),
        profile,
        params: serde_json::to_value(DecodeParams::for_profile(profile)).expect("params serialize"),
        inputs,
    }
}

/// Random inputs, upstream profile.
pub fn generic_upstream() -> CaseSpec {
    spec("generic_upstream", "Six random anchors (headings 0 and 1.57), codes in [-0.5, 0.5], random direction and class logits", &["generic"], Profile::Upstream, random_inputs(&mut case_rng("generic_upstream"), 6, 3))
}

/// Random inputs, paper profile.
pub fn generic_paper() -> CaseSpec {
    spec(
        "generic_paper",
        "Six random anchors, camera-frame codes, wrapped headings",
        &["generic"],
        Profile::Paper,
        random_inputs(&mut case_rng("generic_paper"), 6, 3),
    )
}

/// Zero codes on anchors whose heading is on a bin boundary, with both bins and a tie.
fn boundary_inputs(offset: f64) -> TensorMap {
    let headings = [
        offset,
        offset + PI,
        offset - 1e-12,
        offset + 2.0 * PI,
        -offset,
    ];
    let anchors: Vec<Box3d> = headings
        .iter()
        .map(|&h| Box3d::from_array([10.0, 0.0, -1.0, 3.9, 1.6, 1.56, h]))
        .collect();
    let n = anchors.len();
    let mut map = TensorMap::new();
    map.insert("anchors".into(), to_dyn(boxes_to_rows(&anchors)));
    map.insert("box_codes".into(), to_dyn(Array2::<f64>::zeros((n, 7))));
    let dir: Vec<f64> = (0..n)
        .flat_map(|i| if i % 2 == 0 { [2.0, -1.0] } else { [-1.0, 2.0] })
        .collect();
    map.insert(
        "dir_logits".into(),
        to_dyn(Array2::from_shape_vec((n, 2), dir).expect("shape")),
    );
    map.insert(
        "cls_logits".into(),
        to_dyn(Array2::from_shape_vec((n, 1), vec![0.0; n]).expect("shape")),
    );
    map
}

/// Headings on the bin boundaries, upstream profile (zero codes keep the anchor heading
/// exactly in the LiDAR frame).
pub fn bin_boundary_upstream() -> CaseSpec {
    spec("bin_boundary_upstream", "Anchor headings 0.78539, 0.78539 + pi, 0.78539 - 1e-12, 0.78539 + 2 pi, -0.78539 with zero codes; bins alternate 0, 1", &["bin_boundary", "nondifferentiable"], Profile::Upstream, boundary_inputs(UPSTREAM_DIR_OFFSET))
}

/// Headings on the bin boundaries, paper profile.
pub fn bin_boundary_paper() -> CaseSpec {
    spec("bin_boundary_paper", "Anchor headings pi/4 + k pi and pi/4 - 1e-12 (camera-frame coder: the heading passes through ry and back)", &["bin_boundary", "nondifferentiable"], Profile::Paper, boundary_inputs(FRAC_PI_4))
}

/// Equal direction logits and extreme class logits.
pub fn ties_and_extreme_logits() -> CaseSpec {
    let mut map = random_inputs(&mut case_rng("ties_and_extreme_logits"), 3, 3);
    map.insert(
        "dir_logits".into(),
        to_dyn(
            Array2::from_shape_vec((3, 2), vec![0.5, 0.5, -3.0, -3.0, 1.0, 1.0]).expect("shape"),
        ),
    );
    map.insert(
        "cls_logits".into(),
        to_dyn(
            Array2::from_shape_vec(
                (3, 3),
                vec![800.0, -800.0, 0.0, 40.0, -40.0, 1e-300, -0.0, 36.7, -745.0],
            )
            .expect("shape"),
        ),
    );
    spec("ties_and_extreme_logits", "Direction logits tied in every row (bin 0 wins); class logits +-800, +-40, 0, -0, 1e-300, -745", &["dir_tie", "extreme_logits"], Profile::Upstream, map)
}

/// The fixture file.
pub fn fixture() -> Result<FixtureFile> {
    build_fixture(
        &DecodeDetectionsOp,
        NOTES,
        TOLERANCE,
        GRADIENT_TOLERANCE,
        vec![
            generic_upstream(),
            generic_paper(),
            bin_boundary_upstream(),
            bin_boundary_paper(),
            ties_and_extreme_logits(),
        ],
    )
}
