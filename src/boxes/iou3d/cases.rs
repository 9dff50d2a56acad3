//! Golden cases for the rotated 3D IoU (`fixtures/iou3d_elementwise.json`,
//! `fixtures/iou3d_pairwise.json`).
//!
//! Each public function is one case: a handful of box pairs chosen to land on one edge
//! case. The flags `nondifferentiable`, `ill_conditioned`, `forward_only` and
//! `upstream_margin` are not chosen by hand: they are computed from the pairs
//! ([`crate::iou3d::IouDetail::nondifferentiable`],
//! [`crate::iou3d::IouDetail::ill_conditioned`],
//! [`crate::iou3d::upstream_margin_affects`]) and added to the hand-chosen ones.

use ndarray::Array1;

use crate::boxes::{boxes_to_rows, Box3d};
use crate::cases::{build_fixture, case_rng, CaseSpec};
use crate::fixtures::FixtureFile;
use crate::iou3d::op::{
    random_overlapping_pair, Iou3dElementwiseOp, Iou3dPairwiseOp, GRADIENT_TOLERANCE, TOLERANCE,
};
use crate::iou3d::{iou_pair, upstream_margin_affects, Iou3dParams};
use crate::profile::Profile;
use crate::tensor::{to_dyn, TensorMap};
use crate::Result;

use core::f64::consts::{FRAC_PI_2, FRAC_PI_4, PI, TAU};

/// Every flag used in the IoU fixture files, defined once.
pub const NOTES: &[(&str, &str)] = &[
    ("paper_profile", "Paper profile: IoU = I / U, no floor."),
    ("upstream_profile", "Upstream profile: IoU = I / max(U, 1e-6)."),
    ("identical", "Identical boxes: the IoU is exactly 1 (when the union is above the floor)."),
    ("containment", "One box lies inside the other in BEV and in height."),
    ("shared_edge", "Edges of the two rectangles lie on a common line (coincident or collinear edges)."),
    ("edge_touch", "The rectangles touch along an edge: BEV overlap exactly 0."),
    ("corner_touch", "The rectangles touch at a single corner: BEV overlap exactly 0."),
    ("disjoint", "No overlap (in BEV or in height): IoU exactly 0 and zero gradient."),
    ("rotated_45", "Squares rotated by 45 degrees against each other (regular octagon overlap)."),
    ("rotated_90", "Boxes rotated by 90 degrees (pi/2 in f64 is inexact: cos(pi/2) = 6.1e-17)."),
    ("yaw_near_pi", "Headings at or within 1e-9 of +pi or -pi."),
    ("yaw_2pi_shift", "Headings shifted by 2 pi (and -4 pi): the same rectangle."),
    ("parallel_1e12", "Parallel edges 1e-12 m apart (overlap or gap of 1e-12 m)."),
    ("sub_millimetre", "Boxes below 1 mm: the union is below upstream's 1e-6 floor."),
    ("union_floor", "The upstream union floor max(U, 1e-6) is active for some pair."),
    ("far_10km", "Boxes 10 km from the origin (coordinates of 1e4 m)."),
    ("differ_1e9", "Boxes differing by 1e-9 in one parameter."),
    ("height_tie", "Top or bottom faces at the same height, or touching in height."),
    ("height_partial", "Partial vertical overlap."),
    ("generic", "Random overlapping car-sized pairs in the detection range."),
    ("batch", "Several pairs (pairwise: an N x M matrix with N, M > 1)."),
    ("nondifferentiable", "Some pair sits exactly at a kink of the IoU, decided on the box parameters (equal headings with tied or touching faces, or tied or touching z faces, while the other factors overlap; or the union equals the floor): the gradient is the one-sided piece of spec/iou3d.md (tied faces of box a bound the overlap)."),
    ("ill_conditioned", "Some pair is within f64 rounding of a kink it is provably not on (e.g. a square turned by fl(pi/2), 6.1e-17 rad short of a quarter turn), or its polygon has a crossing of nearly parallel edges (condition above 1e4): f64 cannot pin its gradient (spec/iou3d.md, Decisions)."),
    ("forward_only", "The case has no cotangents and no gradients because some pair is ill_conditioned: compare outputs only (spec/fixtures.md, Reproducibility)."),
    ("upstream_margin", "A faithful port of the upstream overlap kernel (1e-2 m corner margin, float32) would give a different BEV overlap for some pair here: a corner lies outside the other box but within 1 cm of it."),
];

fn b(a: [f64; 7]) -> Box3d {
    Box3d::from_array(a)
}

fn params(profile: Profile) -> Iou3dParams {
    Iou3dParams::for_profile(profile)
}

fn profile_flag(profile: Profile) -> &'static str {
    match profile {
        Profile::Paper => "paper_profile",
        Profile::Upstream => "upstream_profile",
    }
}

/// Adds the computed flags for the given pairs.
fn computed_flags(p: &Iou3dParams, pairs: &[(Box3d, Box3d)], flags: &mut Vec<&'static str>) {
    if pairs
        .iter()
        .any(|(a, c)| iou_pair(p, a, c).nondifferentiable)
    {
        flags.push("nondifferentiable");
    }
    if pairs.iter().any(|(a, c)| {
        let d = iou_pair(p, a, c);
        d.union < p.union_floor
    }) {
        flags.push("union_floor");
    }
    if pairs.iter().any(|(a, c)| upstream_margin_affects(a, c)) {
        flags.push("upstream_margin");
    }
    if pairs.iter().any(|(a, c)| iou_pair(p, a, c).ill_conditioned) {
        flags.push("ill_conditioned");
        flags.push("forward_only");
    }
}

fn elementwise(
    name: &'static str,
    comment: &str,
    flags: &[&'static str],
    profile: Profile,
    pairs: Vec<(Box3d, Box3d)>,
) -> CaseSpec {
    let p = params(profile);
    let mut rng = case_rng(name);
    let mut all = vec![profile_flag(profile)];
    all.extend_from_slice(flags);
    if pairs.len() > 1 && !all.contains(&"batch") {
        all.push("batch");
    }
    computed_flags(&p, &pairs, &mut all);
    let a: Vec<Box3d> = pairs.iter().map(|q| q.0).collect();
    let c: Vec<Box3d> = pairs.iter().map(|q| q.1).collect();
    let mut inputs = TensorMap::new();
    inputs.insert("boxes_a".into(), to_dyn(boxes_to_rows(&a)));
    inputs.insert("boxes_b".into(), to_dyn(boxes_to_rows(&c)));
    let d_iou = rng.uniform_vec(pairs.len(), -1.0, 1.0);
    if !all.contains(&"forward_only") {
        inputs.insert("d_iou".into(), to_dyn(Array1::from_vec(d_iou)));
    }
    CaseSpec {
        name,
        comment: comment.to_string(),
        flags: all,
        group: profile.name(),
        profile,
        params: serde_json::to_value(p).expect("params serialize"),
        inputs,
    }
}

const CAR: [f64; 7] = [10.0, 2.0, -1.0, 3.9, 1.6, 1.56, 0.0];

/// Identical boxes at several headings: IoU exactly 1.
pub fn identical_boxes() -> CaseSpec {
    let pairs = [0.0, 0.7, -2.9, 1.57]
        .iter()
        .map(|&h| {
            let mut x = CAR;
            x[6] = h;
            (b(x), b(x))
        })
        .collect();
    elementwise(
        "identical_boxes",
        "The same car-sized box twice, at headings 0, 0.7, -2.9, 1.57: IoU exactly 1",
        &["identical", "shared_edge"],
        Profile::Paper,
        pairs,
    )
}

/// One box inside the other, both orders, in BEV and in height.
pub fn one_box_inside_another() -> CaseSpec {
    let big = b([0.0, 0.0, 0.0, 4.0, 4.0, 4.0, 0.3]);
    let small = b([0.2, -0.1, 0.1, 1.0, 1.5, 1.0, 1.1]);
    elementwise(
        "one_box_inside_another",
        "A 1 x 1.5 x 1 box inside a rotated 4 m cube, both argument orders: IoU = V_small / V_big",
        &["containment"],
        Profile::Paper,
        vec![(small, big), (big, small)],
    )
}

/// Shared edges: touching side by side, a box flush in a corner of another, and a
/// half-overlap along the long side of rotated boxes.
pub fn shared_edges() -> CaseSpec {
    let a = b([0.0, 0.0, 0.0, 2.0, 2.0, 2.0, 0.0]);
    let side = b([2.0, 0.0, 0.0, 2.0, 2.0, 2.0, 0.0]);
    let flush = b([0.5, 0.5, 0.0, 1.0, 1.0, 2.0, 0.0]);
    let half = b([1.0, 0.0, 0.0, 2.0, 2.0, 2.0, 0.0]);
    elementwise(
        "shared_edges",
        "Side by side (overlap 0), a 1 m square flush in the corner of a 2 m square (two coincident edges), and a half overlap with collinear long edges",
        &["shared_edge", "edge_touch", "containment"],
        Profile::Paper,
        vec![(a, side), (a, flush), (a, half)],
    )
}

/// Touching at one corner only.
pub fn corner_touching() -> CaseSpec {
    let a = b([0.0, 0.0, 0.0, 2.0, 2.0, 2.0, 0.0]);
    let c = b([2.0, 2.0, 0.0, 2.0, 2.0, 2.0, 0.0]);
    let d = b([-2.0, 2.0, 0.5, 2.0, 2.0, 2.0, 0.0]);
    elementwise(
        "corner_touching",
        "Axis-aligned 2 m squares meeting at one corner (two quadrants): IoU 0",
        &["corner_touch"],
        Profile::Paper,
        vec![(a, c), (a, d)],
    )
}

/// Disjoint in BEV (far, and 1 mm apart) and disjoint in height only.
pub fn disjoint_boxes() -> CaseSpec {
    let a = b(CAR);
    let far = b([40.0, -10.0, -1.0, 3.9, 1.6, 1.56, 1.0]);
    let near = b([10.0 + 3.9 + 1e-3, 2.0, -1.0, 3.9, 1.6, 1.56, 0.0]);
    let above = b([10.2, 2.1, -1.0 + 1.56 + 0.5, 3.9, 1.6, 1.56, 0.1]);
    elementwise("disjoint_boxes", "Far apart, 1 mm apart along x, and overlapping in BEV but 0.5 m apart in height: IoU 0, gradient 0", &["disjoint"], Profile::Paper, vec![(a, far), (a, near), (a, above)])
}

/// Squares rotated by 45 and 90 degrees, and a 4 x 2 rectangle crossed with itself.
pub fn squares_rotated_45_and_90() -> CaseSpec {
    let sq = b([0.0, 0.0, 0.0, 2.0, 2.0, 1.0, 0.0]);
    let sq45 = b([0.0, 0.0, 0.0, 2.0, 2.0, 1.0, FRAC_PI_4]);
    let rect = b([0.0, 0.0, 0.0, 4.0, 2.0, 1.0, 0.0]);
    let rect90 = b([0.0, 0.0, 0.0, 4.0, 2.0, 1.0, FRAC_PI_2]);
    elementwise(
        "squares_rotated_45_and_90",
        "2 m square vs itself at 45 deg (octagon, overlap 8(sqrt 2 - 1)), and a 4 x 2 rectangle vs itself at fl(pi/2) (a cross, IoU 1/3)",
        &["rotated_45", "rotated_90"],
        Profile::Paper,
        vec![(sq, sq45), (rect, rect90)],
    )
}

/// A square against itself turned by `fl(π/2)`: 6.1e-17 rad short of a quarter turn, so
/// exactly not a degeneracy, but f64 cannot tell on which side of it the pair lies.
pub fn square_turned_by_fl_half_pi() -> CaseSpec {
    let sq = b([0.0, 0.0, 0.0, 2.0, 2.0, 1.0, 0.0]);
    let sq90 = b([0.0, 0.0, 0.0, 2.0, 2.0, 1.0, FRAC_PI_2]);
    elementwise(
        "square_turned_by_fl_half_pi",
        "2 m square vs itself at heading fl(pi/2) (IoU 1 up to cos(fl(pi/2)) = 6e-17): the relative rotation is 6.1e-17 rad short of a quarter turn, within rounding of a kink, so forward-only",
        &["rotated_90"],
        Profile::Paper,
        vec![(sq, sq90)],
    )
}

/// Headings at and near ±π.
pub fn yaw_near_plus_minus_pi() -> CaseSpec {
    let mut a = CAR;
    a[6] = PI - 1e-9;
    let mut c = CAR;
    c[0] += 0.3;
    c[6] = -PI + 1e-9;
    let mut d = CAR;
    d[6] = PI;
    let mut e = CAR;
    e[1] += 0.2;
    e[6] = -PI;
    elementwise("yaw_near_plus_minus_pi", "Headings pi - 1e-9 vs -pi + 1e-9 (nearly the same orientation), and pi vs -pi with an offset", &["yaw_near_pi"], Profile::Paper, vec![(b(a), b(c)), (b(d), b(e))])
}

/// The same pair with b's heading shifted by 2π and by −4π.
pub fn yaw_shifted_by_2pi() -> CaseSpec {
    let a = b([10.0, 2.0, -1.0, 3.9, 1.6, 1.56, 0.3]);
    let c0 = b([10.5, 2.4, -0.9, 4.1, 1.7, 1.5, 0.6]);
    let mut c1 = c0;
    c1.heading += TAU;
    let mut c2 = c0;
    c2.heading -= 2.0 * TAU;
    elementwise(
        "yaw_shifted_by_2pi",
        "One pair, then b's heading + 2 pi and - 4 pi: the three IoUs agree to rounding",
        &["yaw_2pi_shift"],
        Profile::Paper,
        vec![(a, c0), (a, c1), (a, c2)],
    )
}

/// Parallel edges 1e-12 apart: a sliver overlap and a gap.
pub fn parallel_edges_1e12_apart() -> CaseSpec {
    let a = b([0.0, 0.0, 0.0, 2.0, 2.0, 2.0, 0.0]);
    let overlap = b([2.0 - 1e-12, 0.5, 0.0, 2.0, 2.0, 2.0, 0.0]);
    let gap = b([2.0 + 1e-12, 0.5, 0.0, 2.0, 2.0, 2.0, 0.0]);
    elementwise(
        "parallel_edges_1e12_apart",
        "Axis-aligned 2 m squares overlapping by 1e-12 m and 1e-12 m apart",
        &["parallel_1e12"],
        Profile::Paper,
        vec![(a, overlap), (a, gap)],
    )
}

/// Rotated squares shifted by `2 − 1e-12` along their own x: the shift's f64 components
/// leave a sideways offset of order 1e-16 m whose sign f64 cannot certify.
pub fn rotated_parallel_edges_1e12_apart() -> CaseSpec {
    let ra = b([0.0, 0.0, 0.0, 2.0, 2.0, 2.0, 0.5]);
    let (s, c) = (libm::sin(0.5), libm::cos(0.5));
    let t = 2.0 - 1e-12;
    let rb = b([t * c, t * s, 0.0, 2.0, 2.0, 2.0, 0.5]);
    elementwise(
        "rotated_parallel_edges_1e12_apart",
        "2 m squares at heading 0.5, the second shifted by (2 - 1e-12)(cos 0.5, sin 0.5) in f64: overlap 2e-12 m wide, side edges collinear up to ~1e-16 m (sign not certifiable), so forward-only",
        &["parallel_1e12"],
        Profile::Paper,
        vec![(ra, rb)],
    )
}

fn sub_mm_pairs() -> Vec<(Box3d, Box3d)> {
    let mm = b([0.0, 0.0, 0.0, 1e-3, 1e-3, 1e-3, 0.0]);
    let mm_far = b([5e-3, 0.0, 0.0, 1e-3, 1e-3, 1e-3, 0.0]);
    let half = b([1.0, 1.0, 0.0, 5e-4, 5e-4, 5e-4, 0.4]);
    let half_shift = b([1.0 + 1e-4, 1.0, 0.0, 5e-4, 5e-4, 5e-4, 0.4]);
    vec![(mm, mm), (mm, mm_far), (half, half_shift)]
}

/// Sub-millimetre boxes, paper profile (no union floor).
pub fn sub_millimetre_boxes_paper() -> CaseSpec {
    elementwise("sub_millimetre_boxes_paper", "Identical 1 mm cubes (IoU 1), 1 mm cubes 5 mm apart (IoU 0; upstream's kernel gives 6.0), 0.5 mm cubes shifted by 0.1 mm", &["sub_millimetre", "identical"], Profile::Paper, sub_mm_pairs())
}

/// Sub-millimetre boxes, upstream profile: the union floor 1e-6 dominates.
pub fn sub_millimetre_boxes_upstream() -> CaseSpec {
    elementwise(
        "sub_millimetre_boxes_upstream",
        "The same pairs with upstream's union floor: identical 1 mm cubes get I / 1e-6 = 0.001",
        &["sub_millimetre", "identical"],
        Profile::Upstream,
        sub_mm_pairs(),
    )
}

/// Boxes 10 km from the origin.
pub fn boxes_10km_away() -> CaseSpec {
    let a = b([10_000.0, -10_000.0, 5.0, 3.9, 1.6, 1.56, 0.3]);
    let c = b([10_000.3, -9_999.8, 5.1, 4.0, 1.7, 1.5, 0.5]);
    elementwise(
        "boxes_10km_away",
        "A generic overlapping pair and an identical pair at (1e4, -1e4) m",
        &["far_10km", "identical"],
        Profile::Paper,
        vec![(a, c), (a, a)],
    )
}

/// Boxes differing by 1e-9 in x, in the heading and in the length.
pub fn boxes_differing_by_1e9() -> CaseSpec {
    let a = b([10.0, 2.0, -1.0, 3.9, 1.6, 1.56, 0.2]);
    let mut x = a;
    x.x += 1e-9;
    let mut l = a;
    l.dx += 1e-9;
    elementwise("boxes_differing_by_1e9", "A car box against itself moved by 1e-9 m in x and lengthened by 1e-9 m (long edges exactly collinear: the piece of a's faces): IoU 1 - O(1e-9), never above 1", &["differ_1e9", "shared_edge"], Profile::Paper, vec![(a, x), (a, l)])
}

/// A car box against itself turned by 1e-9 rad: the crossings of nearly parallel edges
/// have condition 1e9, f64 gradients err by ~3e-8.
pub fn box_turned_by_1e9() -> CaseSpec {
    let a = b([10.0, 2.0, -1.0, 3.9, 1.6, 1.56, 0.2]);
    let mut h = a;
    h.heading += 1e-9;
    elementwise("box_turned_by_1e9", "A car box against itself turned by 1e-9 rad: IoU 1 - O(1e-9); the polygon's crossings of nearly parallel edges make the gradient ill-conditioned, so forward-only", &["differ_1e9"], Profile::Paper, vec![(a, h)])
}

/// Same BEV rectangle, partial vertical overlap; top faces tied; touching in height.
pub fn vertical_overlap_and_ties() -> CaseSpec {
    let a = b([0.0, 0.0, 0.0, 2.0, 1.0, 2.0, 0.4]);
    let partial = b([0.3, 0.1, 0.7, 2.0, 1.0, 2.0, 0.5]);
    let top_tie = b([0.3, 0.1, 0.5, 2.0, 1.0, 1.0, 0.5]);
    let touching = b([0.3, 0.1, 2.0, 2.0, 1.0, 2.0, 0.5]);
    elementwise("vertical_overlap_and_ties", "Partial height overlap, equal top faces (z + dz/2 = 1 for both), and boxes stacked so that they touch in height", &["height_partial", "height_tie", "disjoint"], Profile::Paper, vec![(a, partial), (a, top_tie), (a, touching)])
}

/// Two 2 m cubes shifted by 5 mm: the upstream kernel's margin counts the shifted
/// corners as inside and reports 1.005 instead of 0.995.
pub fn cubes_shifted_5mm() -> CaseSpec {
    let a = b([0.0, 0.0, 0.0, 2.0, 2.0, 2.0, 0.0]);
    let c = b([0.005, 0.0, 0.0, 2.0, 2.0, 2.0, 0.0]);
    let d = b([0.0, 0.0, 0.0, 2.0, 2.0, 2.0, 0.3]);
    let e = b([0.004, 0.003, 0.0, 2.0, 2.0, 2.0, 0.3]);
    elementwise("cubes_shifted_5mm", "2 m cubes shifted by 5 mm (true IoU 0.995/1.005 = 0.99502...; upstream's kernel: 1.005), axis-aligned and rotated", &["shared_edge"], Profile::Upstream, vec![(a, c), (d, e)])
}

fn generic_pairs(name: &str, n: usize) -> Vec<(Box3d, Box3d)> {
    let mut rng = case_rng(name);
    rng.next_u64();
    (0..n).map(|_| random_overlapping_pair(&mut rng)).collect()
}

/// Random overlapping pairs, paper profile.
pub fn generic_pairs_paper() -> CaseSpec {
    let name = "generic_pairs_paper";
    elementwise(
        name,
        "Six random overlapping car-sized pairs in the detection range",
        &["generic"],
        Profile::Paper,
        generic_pairs(name, 6),
    )
}

/// Random overlapping pairs, upstream profile.
pub fn generic_pairs_upstream() -> CaseSpec {
    let name = "generic_pairs_upstream";
    elementwise(
        name,
        "Six random overlapping car-sized pairs in the detection range",
        &["generic"],
        Profile::Upstream,
        generic_pairs(name, 6),
    )
}

/// `fixtures/iou3d_elementwise.json`.
pub fn elementwise_fixture() -> Result<FixtureFile> {
    build_fixture(
        &Iou3dElementwiseOp,
        NOTES,
        TOLERANCE,
        GRADIENT_TOLERANCE,
        vec![
            identical_boxes(),
            one_box_inside_another(),
            shared_edges(),
            corner_touching(),
            disjoint_boxes(),
            squares_rotated_45_and_90(),
            square_turned_by_fl_half_pi(),
            yaw_near_plus_minus_pi(),
            yaw_shifted_by_2pi(),
            parallel_edges_1e12_apart(),
            rotated_parallel_edges_1e12_apart(),
            sub_millimetre_boxes_paper(),
            boxes_10km_away(),
            boxes_differing_by_1e9(),
            box_turned_by_1e9(),
            vertical_overlap_and_ties(),
            generic_pairs_paper(),
            sub_millimetre_boxes_upstream(),
            cubes_shifted_5mm(),
            generic_pairs_upstream(),
        ],
    )
}

fn pairwise(
    name: &'static str,
    comment: &str,
    flags: &[&'static str],
    profile: Profile,
    a: Vec<Box3d>,
    c: Vec<Box3d>,
) -> CaseSpec {
    let p = params(profile);
    let mut rng = case_rng(name);
    let mut all = vec![profile_flag(profile)];
    all.extend_from_slice(flags);
    let pairs: Vec<(Box3d, Box3d)> = a
        .iter()
        .flat_map(|x| c.iter().map(move |y| (*x, *y)))
        .collect();
    computed_flags(&p, &pairs, &mut all);
    let mut inputs = TensorMap::new();
    inputs.insert("boxes_a".into(), to_dyn(boxes_to_rows(&a)));
    inputs.insert("boxes_b".into(), to_dyn(boxes_to_rows(&c)));
    let d = rng.uniform_vec(a.len() * c.len(), -1.0, 1.0);
    if !all.contains(&"forward_only") {
        inputs.insert(
            "d_iou".into(),
            to_dyn(ndarray::Array2::from_shape_vec((a.len(), c.len()), d).expect("shape")),
        );
    }
    CaseSpec {
        name,
        comment: comment.to_string(),
        flags: all,
        group: profile.name(),
        profile,
        params: serde_json::to_value(p).expect("params serialize"),
        inputs,
    }
}

/// A 3 x 4 matrix of random boxes near one another, paper profile.
pub fn pairwise_generic_paper() -> CaseSpec {
    let name = "pairwise_generic_paper";
    let pairs = generic_pairs(name, 4);
    let a: Vec<Box3d> = pairs.iter().take(3).map(|q| q.0).collect();
    let c: Vec<Box3d> = pairs
        .iter()
        .map(|q| {
            let mut y = q.1;
            y.x = pairs[0].0.x + (y.x - q.0.x);
            y.y = pairs[0].0.y + (y.y - q.0.y);
            y
        })
        .collect();
    let a: Vec<Box3d> = a
        .iter()
        .map(|x| {
            let mut y = *x;
            y.x = pairs[0].0.x + 0.3 * (x.x - pairs[0].0.x) / 20.0;
            y.y = pairs[0].0.y + 0.3 * (x.y - pairs[0].0.y) / 20.0;
            y
        })
        .collect();
    pairwise(
        name,
        "3 x 4 random car-sized boxes gathered around one point: most pairs overlap",
        &["generic", "batch"],
        Profile::Paper,
        a,
        c,
    )
}

/// A mixed 2 x 3 matrix: identical, contained and disjoint pairs, upstream profile.
pub fn pairwise_mixed_upstream() -> CaseSpec {
    let car = b(CAR);
    let small = b([10.2, 2.1, -1.0, 1.0, 0.8, 0.6, 0.5]);
    let far = b([40.0, -10.0, -1.0, 3.9, 1.6, 1.56, 1.0]);
    let rotated = b([10.0, 2.0, -1.0, 3.9, 1.6, 1.56, FRAC_PI_4]);
    pairwise("pairwise_mixed_upstream", "Rows: a car and the same car at 45 deg; columns: the car (identical), a small box inside it, a far box", &["identical", "containment", "disjoint", "rotated_45", "batch"], Profile::Upstream, vec![car, rotated], vec![car, small, far])
}

/// `fixtures/iou3d_pairwise.json`.
pub fn pairwise_fixture() -> Result<FixtureFile> {
    build_fixture(
        &Iou3dPairwiseOp,
        NOTES,
        TOLERANCE,
        GRADIENT_TOLERANCE,
        vec![pairwise_generic_paper(), pairwise_mixed_upstream()],
    )
}
