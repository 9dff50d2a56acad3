//! Golden cases for supplementary Eq. S1 (`fixtures/box_encode.json`,
//! `fixtures/box_decode.json`).

use crate::box_coder::op::{random_anchor_and_box, BoxDecodeOp, BoxEncodeOp, TOLERANCE};
use crate::box_coder::{encode, BoxCoderParams};
use crate::boxes::{boxes_to_rows, Box3d};
use crate::cases::{build_fixture, case_rng, CaseSpec};
use crate::fixtures::FixtureFile;
use crate::profile::Profile;
use crate::tensor::{to_dyn, TensorMap};
use crate::Result;

use core::f64::consts::PI;

/// Every flag used in the box coder fixture files, defined once.
pub const NOTES: &[(&str, &str)] = &[
    ("paper_profile", "Paper profile: camera-frame residuals of bottom-centred boxes, Eq. S1 as printed, no wrap, no size floor."),
    ("upstream_profile", "Upstream profile: LiDAR-frame residuals of centred boxes, limit_period wrap into [-pi, pi), sizes floored at 1e-5."),
    ("generic", "Random car-sized anchors (headings 0 or 1.57) and boxes near them."),
    ("identity", "Box equal to its anchor: every code is exactly 0."),
    ("angle_wrap", "Heading residuals beyond +-pi, wrapped by limit_period (upstream) or kept (paper)."),
    ("angle_wrap_boundary", "A heading residual exactly pi or -pi: limit_period maps both to -pi (the wrap's jump; derivative 1 on both sides)."),
    ("size_floor", "A size below 1e-5: upstream clamps it (gradient 0), the paper does not."),
    ("large_codes", "Size codes of +-5 (sizes e^5 times the anchor's) and large offsets."),
    ("anchor_1_57", "Anchors at upstream's rotation 1.57 rad (not exactly pi/2)."),
];

fn profile_flag(profile: Profile) -> &'static str {
    match profile {
        Profile::Paper => "paper_profile",
        Profile::Upstream => "upstream_profile",
    }
}

fn spec(
    name: &'static str,
    comment: &str,
    flags: &[&'static str],
    profile: Profile,
    inputs: TensorMap,
) -> CaseSpec {
    let mut all = vec![profile_flag(profile)];
    all.extend_from_slice(flags);
    CaseSpec {
        name,
        comment: comment.to_string(),
        flags: all,
        group: profile.name(),
        profile,
        params: serde_json::to_value(BoxCoderParams::for_profile(profile)).expect("params"),
        inputs,
    }
}

fn encode_case(
    name: &'static str,
    comment: &str,
    flags: &[&'static str],
    profile: Profile,
    boxes: Vec<Box3d>,
    anchors: Vec<Box3d>,
) -> CaseSpec {
    let mut rng = case_rng(name);
    let n = boxes.len();
    let mut inputs = TensorMap::new();
    inputs.insert("boxes".into(), to_dyn(boxes_to_rows(&boxes)));
    inputs.insert("anchors".into(), to_dyn(boxes_to_rows(&anchors)));
    inputs.insert(
        "d_codes".into(),
        crate::tensor::from_flat(&[n, 7], rng.uniform_vec(n * 7, -1.0, 1.0)).expect("shape"),
    );
    spec(name, comment, flags, profile, inputs)
}

fn decode_case(
    name: &'static str,
    comment: &str,
    flags: &[&'static str],
    profile: Profile,
    codes: Vec<[f64; 7]>,
    anchors: Vec<Box3d>,
) -> CaseSpec {
    let mut rng = case_rng(name);
    let n = codes.len();
    let mut inputs = TensorMap::new();
    inputs.insert(
        "codes".into(),
        crate::tensor::from_flat(&[n, 7], codes.concat()).expect("shape"),
    );
    inputs.insert("anchors".into(), to_dyn(boxes_to_rows(&anchors)));
    inputs.insert(
        "d_boxes".into(),
        crate::tensor::from_flat(&[n, 7], rng.uniform_vec(n * 7, -1.0, 1.0)).expect("shape"),
    );
    spec(name, comment, flags, profile, inputs)
}

fn generic(name: &str, n: usize) -> (Vec<Box3d>, Vec<Box3d>) {
    let mut rng = case_rng(name);
    rng.next_u64();
    let (a, g): (Vec<Box3d>, Vec<Box3d>) = (0..n).map(|_| random_anchor_and_box(&mut rng)).unzip();
    (g, a)
}

const ANCHOR: [f64; 7] = [20.0, -3.0, -1.0, 3.9, 1.6, 1.56, 0.0];

fn wrap_boxes() -> (Vec<Box3d>, Vec<Box3d>) {
    let mut a = ANCHOR;
    a[6] = 3.0;
    let mut g1 = a;
    g1[6] = -3.0; // residual -6: wraps to 2 pi - 6
    let mut g2 = a;
    g2[6] = 3.0 + PI; // residual exactly pi (in f64): wraps to -pi
    let mut g3 = ANCHOR;
    g3[6] = -PI; // residual -pi: stays -pi
    let mut g4 = ANCHOR;
    g4[6] = 7.0; // residual 7: wraps to 7 - 2 pi
    let a0 = Box3d::from_array(ANCHOR);
    let aa = Box3d::from_array(a);
    (
        vec![
            Box3d::from_array(g1),
            Box3d::from_array(g2),
            Box3d::from_array(g3),
            Box3d::from_array(g4),
        ],
        vec![aa, aa, a0, a0],
    )
}

/// Random boxes against car anchors, paper profile.
pub fn encode_generic_paper() -> CaseSpec {
    let name = "encode_generic_paper";
    let (g, a) = generic(name, 5);
    encode_case(
        name,
        "Five random boxes near car anchors",
        &["generic", "anchor_1_57"],
        Profile::Paper,
        g,
        a,
    )
}

/// Random boxes against car anchors, upstream profile.
pub fn encode_generic_upstream() -> CaseSpec {
    let name = "encode_generic_upstream";
    let (g, a) = generic(name, 5);
    encode_case(
        name,
        "Five random boxes near car anchors",
        &["generic", "anchor_1_57"],
        Profile::Upstream,
        g,
        a,
    )
}

/// A box equal to its anchor.
pub fn encode_identity() -> CaseSpec {
    let a = Box3d::from_array(ANCHOR);
    encode_case(
        "encode_identity",
        "The anchor itself: all codes 0",
        &["identity"],
        Profile::Upstream,
        vec![a],
        vec![a],
    )
}

/// Heading residuals beyond ±π, upstream.
pub fn encode_angle_wrap_upstream() -> CaseSpec {
    let (g, a) = wrap_boxes();
    encode_case(
        "encode_angle_wrap_upstream",
        "Residuals -6, pi, -pi, 7 rad: wrapped into [-pi, pi) by limit_period",
        &["angle_wrap", "angle_wrap_boundary"],
        Profile::Upstream,
        g,
        a,
    )
}

/// The same residuals in the paper profile (ry form, no wrap).
pub fn encode_angle_wrap_paper() -> CaseSpec {
    let (g, a) = wrap_boxes();
    encode_case(
        "encode_angle_wrap_paper",
        "The same boxes: the paper's theta_t = theta_g - theta_a is not wrapped",
        &["angle_wrap", "angle_wrap_boundary"],
        Profile::Paper,
        g,
        a,
    )
}

/// A size below the floor.
pub fn encode_size_floor_upstream() -> CaseSpec {
    let a = Box3d::from_array(ANCHOR);
    let mut g = ANCHOR;
    g[3] = 1e-7;
    g[5] = 2e-5;
    encode_case(
        "encode_size_floor_upstream",
        "Box length 1e-7 (clamped to 1e-5, zero gradient) and height 2e-5 (above the floor)",
        &["size_floor"],
        Profile::Upstream,
        vec![Box3d::from_array(g)],
        vec![a],
    )
}

/// The same box, paper profile: no floor.
pub fn encode_size_floor_paper() -> CaseSpec {
    let a = Box3d::from_array(ANCHOR);
    let mut g = ANCHOR;
    g[3] = 1e-7;
    g[5] = 2e-5;
    encode_case(
        "encode_size_floor_paper",
        "Box length 1e-7: the paper has no floor, log(1e-7 / l_a)",
        &["size_floor"],
        Profile::Paper,
        vec![Box3d::from_array(g)],
        vec![a],
    )
}

/// `fixtures/box_encode.json`.
pub fn encode_fixture() -> Result<FixtureFile> {
    build_fixture(
        &BoxEncodeOp,
        NOTES,
        TOLERANCE,
        TOLERANCE,
        vec![
            encode_generic_paper(),
            encode_angle_wrap_paper(),
            encode_size_floor_paper(),
            encode_generic_upstream(),
            encode_identity(),
            encode_angle_wrap_upstream(),
            encode_size_floor_upstream(),
        ],
    )
}

fn generic_codes(name: &str, profile: Profile) -> (Vec<[f64; 7]>, Vec<Box3d>) {
    let (g, a) = generic(name, 5);
    let codes = encode(&BoxCoderParams::for_profile(profile), &g, &a).expect("valid");
    (
        codes
            .outer_iter()
            .map(|r| [r[0], r[1], r[2], r[3], r[4], r[5], r[6]])
            .collect(),
        a,
    )
}

/// Codes of random boxes, paper profile.
pub fn decode_generic_paper() -> CaseSpec {
    let name = "decode_generic_paper";
    let (c, a) = generic_codes(name, Profile::Paper);
    decode_case(
        name,
        "Codes of five random boxes near car anchors",
        &["generic", "anchor_1_57"],
        Profile::Paper,
        c,
        a,
    )
}

/// Codes of random boxes, upstream profile.
pub fn decode_generic_upstream() -> CaseSpec {
    let name = "decode_generic_upstream";
    let (c, a) = generic_codes(name, Profile::Upstream);
    decode_case(
        name,
        "Codes of five random boxes near car anchors",
        &["generic", "anchor_1_57"],
        Profile::Upstream,
        c,
        a,
    )
}

fn large() -> (Vec<[f64; 7]>, Vec<Box3d>) {
    let a = Box3d::from_array(ANCHOR);
    (
        vec![
            [3.0, -2.5, 1.5, 5.0, -5.0, 0.5, 4.0],
            [-1.0, 0.5, -0.25, -5.0, 5.0, -0.5, -7.0],
        ],
        vec![a, a],
    )
}

/// Large codes, upstream: headings not wrapped on decoding.
pub fn decode_large_codes_upstream() -> CaseSpec {
    let (c, a) = large();
    decode_case(
        "decode_large_codes_upstream",
        "Size codes +-5, offsets of several diagonals, angle codes 4 and -7 (decoding never wraps)",
        &["large_codes", "angle_wrap"],
        Profile::Upstream,
        c,
        a,
    )
}

/// Large codes, paper profile.
pub fn decode_large_codes_paper() -> CaseSpec {
    let (c, a) = large();
    decode_case(
        "decode_large_codes_paper",
        "Size codes +-5, offsets of several diagonals, angle codes 4 and -7",
        &["large_codes", "angle_wrap"],
        Profile::Paper,
        c,
        a,
    )
}

/// `fixtures/box_decode.json`.
pub fn decode_fixture() -> Result<FixtureFile> {
    build_fixture(
        &BoxDecodeOp,
        NOTES,
        TOLERANCE,
        TOLERANCE,
        vec![
            decode_generic_paper(),
            decode_large_codes_paper(),
            decode_generic_upstream(),
            decode_large_codes_upstream(),
        ],
    )
}
