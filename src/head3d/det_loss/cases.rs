//! Golden cases for `L_det` (`fixtures/det_loss.json`).
//!
//! Each case has 12 anchors (one row of two cells × three classes × two rotations of the
//! KITTI sizes) and a batch of one or two samples; labels are drawn per case, targets are
//! the encoding of a box near the anchor, and predictions sit near the targets so that no
//! residual is on a kink unless the case says so.

use ndarray::{Array0, Array2, Array3, Array5};

use crate::anchors::{anchors_from_tensor, generate, AnchorParams};
use crate::box_coder::encode_one;
use crate::boxes::Box3d;
use crate::cases::{build_fixture, case_rng, CaseSpec};
use crate::det_loss::op::{
    predictions_near_targets, DetLossOp, GRADIENT_TOLERANCE, TERMS, TOLERANCE,
};
use crate::det_loss::{target_heading, DetLossParams, UPSTREAM_BETA};
use crate::fixtures::FixtureFile;
use crate::profile::Profile;
use crate::rng::SeededRng;
use crate::tensor::{to_dyn, TensorMap};
use crate::Result;

/// Every flag used in `det_loss.json`, defined once.
pub const NOTES: &[(&str, &str)] = &[
    ("paper_profile", "Paper profile: L1, average over positives, direction offset pi/4, camera-frame coder."),
    ("upstream_profile", "Upstream profile: smooth-L1 beta 1/9, normalisers (P + 10) B and max(P, 10) B, direction offset 0.78539, LiDAR-frame coder."),
    ("upstream_clamp_active", "Upstream: fewer than 10 positives per sample on average, so max(P, 10) = 10."),
    ("many_positives", "More than 10 positives in a sample."),
    ("no_positives", "No positive anchor: the regression, IoU and direction terms are 0 with zero gradients; L_cls is normalised by 1 (paper) or 10 B (upstream)."),
    ("ignored_anchors", "Some anchors are ignored (label -1): weight 0 in L_cls, large logits there change nothing."),
    ("focal_zero_logit", "Some class logits are exactly 0: the analytic focal derivative is returned (z = 1: -0.0746, z = 0: 0.2237 per unit seed), not upstream autograd's value at the kinks of max(x, 0) and |x|."),
    ("l1_zero_residual", "Some regression residual is exactly 0: rho'(0) = 0 is returned."),
    ("smooth_l1_at_beta", "Some regression residual is exactly beta = 1/9: the linear branch (derivative sign(d) = d/beta there)."),
    ("dir_bin_boundary", "Some positive's target heading minus the offset is within 1e-9 rad of a bin boundary (0, pi or 2 pi): float32 can flip its bin."),
    ("large_logits", "Class logits of +-30 and +-800: the stable log-sigmoid form keeps every term finite and exact."),
];

/// One row of two cells of KITTI anchors, 12 in all.
pub fn small_anchors(profile: Profile) -> Array5<f64> {
    let mut p = AnchorParams::for_profile(profile);
    p.range = [10.0, -2.0, -3.0, 14.0, 2.0, 1.0];
    p.grid = [1, 2];
    generate(&p).expect("valid anchors")
}

fn scalar(v: f64) -> ndarray::ArrayD<f64> {
    Array0::from_elem((), v).into_dyn()
}

/// Inputs of one case: labels `(B, A)` given; targets = the encoding of a box near each
/// positive anchor; predictions near the targets.
fn make_inputs(profile: Profile, name: &str, labels: Array2<f64>) -> (TensorMap, Array3<f64>) {
    let p = DetLossParams::for_profile(profile);
    let anchors = small_anchors(profile);
    let (flat, n_c, _) = anchors_from_tensor(anchors.view()).expect("valid");
    let mut rng = case_rng(name);
    let (n_b, n_a) = labels.dim();
    let mut targets = Array3::zeros((n_b, n_a, 7));
    for b in 0..n_b {
        for a in 0..n_a {
            if labels[[b, a]] > 0.0 {
                let t = encode_one(&p.coder, &near(&mut rng, &flat[a]), &flat[a]);
                for k in 0..7 {
                    targets[[b, a, k]] = t[k];
                }
            }
        }
    }
    let (cls, codes, dir) = predictions_near_targets(&mut rng, &labels, &targets, n_c);
    let mut map = TensorMap::new();
    map.insert("cls_logits".into(), to_dyn(cls));
    map.insert("box_codes".into(), to_dyn(codes));
    map.insert("dir_logits".into(), to_dyn(dir));
    map.insert("anchors".into(), to_dyn(anchors));
    map.insert("labels".into(), to_dyn(labels));
    map.insert("box_targets".into(), to_dyn(targets.clone()));
    for (i, t) in TERMS.iter().enumerate() {
        // Distinct seeds per term so that a gradient of the wrong term is caught.
        map.insert(format!("d_{t}"), scalar(0.5 + 0.25 * i as f64));
    }
    (map, targets)
}

/// A box within ±0.4 m, ±10 % and ±0.4 rad of the anchor (any heading flip kept out).
fn near(rng: &mut SeededRng, a: &Box3d) -> Box3d {
    Box3d::from_array([
        a.x + rng.uniform(-0.4, 0.4),
        a.y + rng.uniform(-0.4, 0.4),
        a.z + rng.uniform(-0.2, 0.2),
        a.dx * rng.uniform(0.9, 1.1),
        a.dy * rng.uniform(0.9, 1.1),
        a.dz * rng.uniform(0.9, 1.1),
        a.heading + rng.uniform(-0.4, 0.4),
    ])
}

/// Labels: each anchor positive (its own class) with probability `pos`, ignored with
/// probability `ign`, else negative.
fn random_labels(name: &str, n_b: usize, pos: f64, ign: f64) -> Array2<f64> {
    let mut rng = case_rng(name);
    for _ in 0..7 {
        rng.next_u64(); // decorrelate from the stream make_inputs draws
    }
    let mut l = Array2::zeros((n_b, 12));
    for b in 0..n_b {
        for a in 0..12 {
            let u = rng.uniform01();
            l[[b, a]] = if u < pos {
                ((a / 2) % 3 + 1) as f64
            } else if u < pos + ign {
                -1.0
            } else {
                0.0
            };
        }
    }
    l
}

fn flags_of(
    profile: Profile,
    labels: &Array2<f64>,
    inputs: &TensorMap,
    extra: &[&'static str],
) -> Vec<&'static str> {
    let p = DetLossParams::for_profile(profile);
    let mut f = vec![match profile {
        Profile::Paper => "paper_profile",
        Profile::Upstream => "upstream_profile",
    }];
    f.extend_from_slice(extra);
    let n_b = labels.nrows();
    let total = labels.iter().filter(|&&l| l > 0.0).count();
    if total == 0 {
        f.push("no_positives");
    }
    if profile == Profile::Upstream && total > 0 && (total as f64) / (n_b as f64) < 10.0 {
        f.push("upstream_clamp_active");
    }
    if labels
        .rows()
        .into_iter()
        .any(|r| r.iter().filter(|&&l| l > 0.0).count() > 10)
    {
        f.push("many_positives");
    }
    if labels.iter().any(|&l| l < 0.0) {
        f.push("ignored_anchors");
    }
    let cls = &inputs["cls_logits"];
    if cls.iter().any(|&x| x == 0.0) {
        f.push("focal_zero_logit");
    }
    if cls.iter().any(|&x| x.abs() >= 30.0) {
        f.push("large_logits");
    }
    let (codes, targets) = (&inputs["box_codes"], &inputs["box_targets"]);
    let anchors = inputs["anchors"]
        .clone()
        .into_dimensionality::<ndarray::Ix5>()
        .expect("5-d");
    let (flat, _, _) = anchors_from_tensor(anchors.view()).expect("valid");
    let mut zero = false;
    let mut at_beta = false;
    let mut boundary = false;
    for b in 0..n_b {
        for a in 0..labels.ncols() {
            if labels[[b, a]] <= 0.0 {
                continue;
            }
            for k in 0..6 {
                let d = codes[[b, a, k]] - targets[[b, a, k]];
                zero |= d == 0.0;
                at_beta |= d.abs() == UPSTREAM_BETA;
            }
            let mut t = [0.0; 7];
            for k in 0..7 {
                t[k] = targets[[b, a, k]];
            }
            let h = target_heading(&p, &t, &flat[a]);
            let v =
                crate::box_coder::limit_period(h - p.dir_offset, 0.0, 2.0 * core::f64::consts::PI);
            let pi = core::f64::consts::PI;
            boundary |= v.abs() < 1e-9 || (v - pi).abs() < 1e-9 || (v - 2.0 * pi).abs() < 1e-9;
        }
    }
    if zero {
        f.push("l1_zero_residual");
    }
    if at_beta && profile == Profile::Upstream {
        f.push("smooth_l1_at_beta");
    }
    if boundary {
        f.push("dir_bin_boundary");
    }
    f
}

fn case(
    name: &'static str,
    comment: &str,
    extra: &[&'static str],
    profile: Profile,
    inputs: TensorMap,
    labels: &Array2<f64>,
) -> CaseSpec {
    CaseSpec {
        name,
        comment: comment.to_string(),
        flags: flags_of(profile, labels, &inputs, extra),
        group: profile.name(),
        profile,
        params: serde_json::to_value(DetLossParams::for_profile(profile)).expect("params"),
        inputs,
    }
}

fn generic(name: &'static str, profile: Profile) -> CaseSpec {
    let labels = random_labels(name, 2, 0.3, 0.15);
    let (inputs, _) = make_inputs(profile, name, labels.clone());
    case(
        name,
        "Two samples, about 30 % positives and 15 % ignored anchors; predictions near the targets",
        &[],
        profile,
        inputs,
        &labels,
    )
}

/// Random batch, paper.
pub fn generic_paper() -> CaseSpec {
    generic("generic_paper", Profile::Paper)
}

/// Random batch, upstream.
pub fn generic_upstream() -> CaseSpec {
    generic("generic_upstream", Profile::Upstream)
}

fn many(name: &'static str, profile: Profile) -> CaseSpec {
    let mut labels = Array2::zeros((1, 12));
    for a in 0..12 {
        labels[[0, a]] = ((a / 2) % 3 + 1) as f64;
    }
    let (inputs, _) = make_inputs(profile, name, labels.clone());
    case(
        name,
        "Every one of the 12 anchors positive: above upstream's clamp of 10",
        &[],
        profile,
        inputs,
        &labels,
    )
}

/// All 12 anchors positive, paper.
pub fn many_positives_paper() -> CaseSpec {
    many("many_positives_paper", Profile::Paper)
}

/// All 12 anchors positive, upstream.
pub fn many_positives_upstream() -> CaseSpec {
    many("many_positives_upstream", Profile::Upstream)
}

fn none(name: &'static str, profile: Profile) -> CaseSpec {
    let mut labels = random_labels(name, 1, 0.0, 0.3);
    labels[[0, 0]] = 0.0;
    let (inputs, _) = make_inputs(profile, name, labels.clone());
    case(name, "No positives", &[], profile, inputs, &labels)
}

/// No positives, paper.
pub fn no_positives_paper() -> CaseSpec {
    none("no_positives_paper", Profile::Paper)
}

/// No positives, upstream.
pub fn no_positives_upstream() -> CaseSpec {
    none("no_positives_upstream", Profile::Upstream)
}

fn kinks(name: &'static str, profile: Profile) -> CaseSpec {
    let labels = random_labels(name, 1, 0.5, 0.1);
    let (mut inputs, _) = make_inputs(profile, name, labels.clone());
    let mut cls = inputs["cls_logits"].clone();
    let mut codes = inputs["box_codes"].clone();
    let mut targets = inputs["box_targets"].clone();
    let mut first = true;
    for a in 0..12 {
        // Zero logits at a positive's own class and at a negative class.
        cls[[0, a, 0]] = 0.0;
        if labels[[0, a]] > 0.0 {
            if first {
                // Residuals exactly 0 (the x code) and exactly beta (the z code).
                codes[[0, a, 0]] = targets[[0, a, 0]];
                targets[[0, a, 2]] = 0.0;
                codes[[0, a, 2]] = UPSTREAM_BETA;
                first = false;
            }
            // A large logit elsewhere.
            cls[[0, a, 2]] = if a % 2 == 0 { 30.0 } else { -800.0 };
        } else {
            cls[[0, a, 1]] = if a % 2 == 0 { -30.0 } else { 800.0 };
        }
    }
    inputs.insert("box_targets".into(), targets);
    inputs.insert("cls_logits".into(), cls);
    inputs.insert("box_codes".into(), codes);
    case(name, "Exactly-zero logits, a residual of exactly 0 and one of exactly 1/9, logits of +-30 and +-800", &[], profile, inputs, &labels)
}

/// Kinks and large logits, paper.
pub fn kinks_and_large_logits_paper() -> CaseSpec {
    kinks("kinks_and_large_logits_paper", Profile::Paper)
}

/// Kinks and large logits, upstream.
pub fn kinks_and_large_logits_upstream() -> CaseSpec {
    kinks("kinks_and_large_logits_upstream", Profile::Upstream)
}

/// Target headings on and next to the direction-bin boundaries (upstream offset 0.78539).
pub fn dir_boundary_headings_upstream() -> CaseSpec {
    let name = "dir_boundary_headings_upstream";
    let profile = Profile::Upstream;
    let mut labels = Array2::zeros((1, 12));
    for a in 0..6 {
        labels[[0, 2 * a]] = ((a % 3) + 1) as f64; // the rotation-0 anchors, heading 0
    }
    let (mut inputs, _) = make_inputs(profile, name, labels.clone());
    let mut targets = inputs["box_targets"].clone();
    let mut codes = inputs["box_codes"].clone();
    let off = crate::det_loss::UPSTREAM_DIR_OFFSET;
    let pi = core::f64::consts::PI;
    // heading_g = t_6 + 0: exactly the offset (v = 0, bin 0), 1e-12 below it (v just under
    // 2π, bin 1), and offset + π (v ≈ π: bin by the f64 rounding of the formula).
    let headings = [
        off,
        off - 1e-12,
        off + pi,
        off + pi - 1e-12,
        off + 1e-12,
        -pi + off,
    ];
    for (i, h) in headings.iter().enumerate() {
        let a = 2 * i;
        targets[[0, a, 6]] = *h;
        codes[[0, a, 6]] = *h + 0.1;
    }
    inputs.insert("box_targets".into(), targets);
    inputs.insert("box_codes".into(), codes);
    case(name, "Target headings at the offset 0.78539, 1e-12 below and above it, and at offset + pi (and 1e-12 below)", &[], profile, inputs, &labels)
}

/// Target headings on the boundary, paper (offset π/4; the camera-frame angle code is
/// `θ_t = −(heading_g − heading_a)` for these anchors).
pub fn dir_boundary_headings_paper() -> CaseSpec {
    let name = "dir_boundary_headings_paper";
    let profile = Profile::Paper;
    let mut labels = Array2::zeros((1, 12));
    for a in 0..6 {
        labels[[0, 2 * a]] = ((a % 3) + 1) as f64;
    }
    let (mut inputs, _) = make_inputs(profile, name, labels.clone());
    let mut targets = inputs["box_targets"].clone();
    let mut codes = inputs["box_codes"].clone();
    let q = core::f64::consts::FRAC_PI_4;
    let pi = core::f64::consts::PI;
    let headings = [q, q - 1e-12, q + pi, q + pi - 1e-12, q + 1e-12, -pi + q];
    for (i, h) in headings.iter().enumerate() {
        let a = 2 * i;
        targets[[0, a, 6]] = -*h;
        codes[[0, a, 6]] = -*h - 0.1;
    }
    inputs.insert("box_targets".into(), targets);
    inputs.insert("box_codes".into(), codes);
    case(
        name,
        "Target headings at pi/4, 1e-12 below and above it, and at pi/4 + pi (and 1e-12 below)",
        &[],
        profile,
        inputs,
        &labels,
    )
}

/// `fixtures/det_loss.json`.
pub fn fixture() -> Result<FixtureFile> {
    build_fixture(
        &DetLossOp,
        NOTES,
        TOLERANCE,
        GRADIENT_TOLERANCE,
        vec![
            generic_paper(),
            many_positives_paper(),
            no_positives_paper(),
            kinks_and_large_logits_paper(),
            dir_boundary_headings_paper(),
            generic_upstream(),
            many_positives_upstream(),
            no_positives_upstream(),
            kinks_and_large_logits_upstream(),
            dir_boundary_headings_upstream(),
        ],
    )
}
