//! Golden cases for Eq. 4, LiDAR feature imitation: `fixtures/imitation_adapter.json`,
//! `fixtures/imitation_mask.json`, `fixtures/imitation.json`,
//! `fixtures/imitation_scale_update.json`.
//!
//! Each public function is one case. Sizes are tiny; values are dyadic (exact sums)
//! unless the case says `generic_values`.

use std::f64::consts::FRAC_PI_4;

use ndarray::{Array1, Array3, ArrayD, IxDyn};

use crate::cases::{build_fixture, case_rng, CaseSpec};
use crate::fixtures::FixtureFile;
use crate::imitation::op::{
    random_cars, AdapterParams, ImitationAdapterOp, ImitationLossOp, ImitationMaskOp,
    ImitationScaleUpdateOp, ImitationSetParams, MASK_TOLERANCE, TOLERANCE,
};
use crate::imitation::{ImitationParams, ScaleUpdateParams};
use crate::imitation_mask::{
    BoundaryRule, CellPositions, ForegroundMaskParams, HeightRule, UPSTREAM_RANGE,
};
use crate::profile::Profile;
use crate::rng::SeededRng;
use crate::tensor::TensorMap;
use crate::Result;

/// Every flag used in the four imitation fixture files, defined once.
pub const NOTES: &[(&str, &str)] = &[
    ("paper_profile", "Parameters follow the paper profile (sum of squares / N_pos, scale = mean of non-zero |F_lidar|; voxel centres, closed boxes, 3D heights)."),
    ("upstream_profile", "Parameters follow the upstream profile (half mean over channels / max(N_pos, 10) / N, given running scale; anchor grid, BEV-only boxes with a 1e-5 margin)."),
    ("default_params", "The profile's full default parameters."),
    ("bev", "A 2D (N, C, Y, X) feature / BEV grid."),
    ("volume", "A 3D (N, C, Z, Y, X) feature / grid."),
    ("pair_set", "Both pairs (bev and volume) at once: the loss is their sum."),
    ("relu", "The adapter ends with a ReLU; pre-activations are at least 0.2 away from 0 unless relu_kink says otherwise."),
    ("relu_kink", "Some pre-activations are exactly 0: value 0 and derivative 0 (PyTorch's convention)."),
    ("empty_mask", "No positive cell: the paper loss is defined as 0 (0/0 avoided), the upstream one is 0/max(0, 10); all gradients are exactly 0."),
    ("full_mask", "Every cell is foreground and every LiDAR cell non-empty."),
    ("zero_channel", "A LiDAR channel is zero everywhere: its paper scale is the defined 1; cells stay positive through the other channels."),
    ("empty_cells", "Some LiDAR cells are zero in every channel: M_sp removes them although M_fg covers them."),
    ("clamp_active", "N_pos < 10: the upstream normaliser is the clamp 10."),
    ("clamp_inactive", "N_pos > 10: the upstream normaliser is N_pos."),
    ("batch", "N = 2: N_pos counts both samples; upstream divides by N."),
    ("edge_exact", "Cell points lie exactly on box edges (axis-aligned): closed rule includes them, strict rule without margin excludes them."),
    ("rotated_45", "A box at 45 degrees whose edges or corners pass through cell points: the closed rule is decided exactly (real local coordinates from libm's f64 cos/sin) and those cells are f64_unstable; the 1e-5 margin includes them beyond doubt."),
    ("anchor_grid", "Upstream cell points x_min + i (x_max - x_min)/(X - 1)."),
    ("padding_rows", "All-zero box rows are padding and skipped."),
    ("no_boxes", "M = 0 boxes: the mask is all zero."),
    ("covers_everything", "One box covers the whole range: the mask is all one."),
    ("update", "More than min_cells positive cells: the running scale moves."),
    ("no_update", "At most min_cells positive cells: the running scale is unchanged."),
    ("generic_values", "Features and parameters are generic f64, not dyadic."),
];

#[derive(Clone, Copy)]
enum Values {
    Dyadic,
    Generic,
}

fn draw(rng: &mut SeededRng, len: usize, lo: f64, hi: f64, values: Values) -> Vec<f64> {
    match values {
        Values::Dyadic => rng.dyadic_vec(len, lo, hi, 6),
        Values::Generic => rng.uniform_vec(len, lo, hi),
    }
}

fn tensor(shape: &[usize], data: Vec<f64>) -> ArrayD<f64> {
    ArrayD::from_shape_vec(IxDyn(shape), data).expect("shape matches data")
}

fn spec(
    name: &'static str,
    comment: &str,
    flags: &[&'static str],
    group: &'static str,
    profile: Profile,
    params: serde_json::Value,
    inputs: TensorMap,
) -> CaseSpec {
    CaseSpec {
        name,
        comment: comment.to_string(),
        flags: flags.to_vec(),
        group,
        profile,
        params,
        inputs,
    }
}

// ---------------------------------------------------------------------------------------
// Adapter.

fn adapter_case(
    name: &'static str,
    comment: &str,
    flags: &[&'static str],
    relu: bool,
    shape: &[usize],
    c_out: usize,
    values: Values,
) -> CaseSpec {
    let mut rng = case_rng(name);
    let c_in = shape[1];
    let len: usize = shape.iter().product();
    let mut out_shape = shape.to_vec();
    out_shape[1] = c_out;
    let out_len: usize = out_shape.iter().product();
    let mut inputs = TensorMap::new();
    inputs.insert(
        "feature".into(),
        tensor(shape, draw(&mut rng, len, -1.0, 1.0, values)),
    );
    inputs.insert(
        "weight".into(),
        tensor(
            &[c_out, c_in],
            draw(&mut rng, c_out * c_in, -0.1, 0.1, values),
        ),
    );
    // |b| in [0.3 + 0.1 C_in, ...) keeps |z| >= 0.3 (|W F| <= 0.1 C_in), with random signs.
    let bias: Vec<f64> = (0..c_out)
        .map(|_| {
            let m = 0.25 + 0.1 * c_in as f64 + draw(&mut rng, 1, 0.0, 0.25, values)[0];
            if rng.below(2) == 0 {
                m
            } else {
                -m
            }
        })
        .collect();
    inputs.insert("bias".into(), tensor(&[c_out], bias));
    inputs.insert(
        "d_adapted".into(),
        tensor(&out_shape, draw(&mut rng, out_len, -1.0, 1.0, values)),
    );
    let group = if relu { "relu" } else { "linear" };
    let params = serde_json::to_value(AdapterParams {
        profile: Profile::Upstream,
        relu,
    })
    .expect("params serialize");
    spec(
        name,
        comment,
        flags,
        group,
        Profile::Upstream,
        params,
        inputs,
    )
}

/// 2D, no ReLU.
pub fn adapter_bev_linear() -> CaseSpec {
    adapter_case(
        "adapter_bev_linear",
        "Conv2d k=1, C_in 3 -> C_out 2 on a 3 x 4 map, no ReLU",
        &["bev", "generic_values"],
        false,
        &[1, 3, 3, 4],
        2,
        Values::Generic,
    )
}

/// 3D, no ReLU, N = 2.
pub fn adapter_volume_linear_batch() -> CaseSpec {
    adapter_case(
        "adapter_volume_linear_batch",
        "Conv3d k=1, C_in 2 -> C_out 3 on a 2 x 2 x 3 volume, N = 2, no ReLU",
        &["volume", "batch", "generic_values"],
        false,
        &[2, 2, 2, 2, 3],
        3,
        Values::Generic,
    )
}

/// 3D with the ReLU, away from 0.
pub fn adapter_volume_relu() -> CaseSpec {
    adapter_case(
        "adapter_volume_relu",
        "Conv3d k=1 with ReLU; |pre-activation| >= 0.3, channels with negative bias are cut",
        &["volume", "relu"],
        true,
        &[1, 3, 2, 2, 2],
        3,
        Values::Dyadic,
    )
}

/// Pre-activations exactly 0 under the ReLU.
pub fn adapter_relu_exact_zero() -> CaseSpec {
    let name = "adapter_relu_exact_zero";
    let mut inputs = TensorMap::new();
    // z = W F + b over 4 cells: channel 0 has z = (0.5, 0, 0.25, 0), channel 1 = (0, 1, 0, -1).
    inputs.insert(
        "feature".into(),
        tensor(&[1, 2, 1, 4], vec![1.0, 0.0, 0.5, 0.0, 0.0, 1.0, 0.0, -1.0]),
    );
    inputs.insert("weight".into(), tensor(&[2, 2], vec![0.5, 0.0, 0.0, 1.0]));
    inputs.insert("bias".into(), tensor(&[2], vec![0.0, 0.0]));
    inputs.insert(
        "d_adapted".into(),
        tensor(&[1, 2, 1, 4], vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0]),
    );
    let _ = case_rng(name);
    let params = serde_json::to_value(AdapterParams {
        profile: Profile::Upstream,
        relu: true,
    })
    .expect("params serialize");
    spec(
        name,
        "ReLU with pre-activations exactly 0 (cells 1 and 3 of channel 0, 0 and 2 of channel 1): value and gradient 0 there; z = -1 at cell 3 of channel 1",
        &["bev", "relu", "relu_kink"],
        "relu",
        Profile::Upstream,
        params,
        inputs,
    )
}

/// Every adapter case.
pub fn adapter_cases() -> Vec<CaseSpec> {
    vec![
        adapter_bev_linear(),
        adapter_volume_linear_batch(),
        adapter_volume_relu(),
        adapter_relu_exact_zero(),
    ]
}

/// `fixtures/imitation_adapter.json`.
pub fn adapter_fixture() -> Result<FixtureFile> {
    build_fixture(
        &ImitationAdapterOp,
        NOTES,
        TOLERANCE,
        TOLERANCE,
        adapter_cases(),
    )
}

// ---------------------------------------------------------------------------------------
// Foreground mask.

fn mask_params(profile: Profile, range: [f64; 6], grid: &[usize]) -> ForegroundMaskParams {
    ForegroundMaskParams {
        range,
        grid: grid.to_vec(),
        ..ForegroundMaskParams::for_profile(profile)
    }
}

fn mask_case(
    name: &'static str,
    comment: &str,
    flags: &[&'static str],
    group: &'static str,
    p: ForegroundMaskParams,
    boxes: Array3<f64>,
) -> CaseSpec {
    let mut inputs = TensorMap::new();
    inputs.insert("boxes".into(), boxes.into_dyn());
    let profile = p.profile;
    spec(
        name,
        comment,
        flags,
        group,
        profile,
        serde_json::to_value(p).expect("params serialize"),
        inputs,
    )
}

fn boxes(rows: &[Vec<[f64; 7]>]) -> Array3<f64> {
    let m = rows.iter().map(|r| r.len()).max().unwrap_or(0);
    let mut a = Array3::zeros((rows.len(), m, 7));
    for (n, list) in rows.iter().enumerate() {
        for (i, b) in list.iter().enumerate() {
            for (j, &v) in b.iter().enumerate() {
                a[[n, i, j]] = v;
            }
        }
    }
    a
}

/// 1 m voxel centres; a 2 x 2 box with its edges through cell centres.
const UNIT_RANGE: [f64; 6] = [0.0, 0.0, -1.0, 4.0, 4.0, 1.0];

/// Closed rule on axis-aligned edges.
pub fn mask_edges_closed_paper() -> CaseSpec {
    mask_case(
        "mask_edges_closed_paper",
        "Voxel centres {0.5, ..., 3.5}^2; box 2 x 2 at (1.5, 1.5): centres 0.5 and 2.5 lie on its edges and count (9 cells)",
        &["paper_profile", "bev", "edge_exact"],
        "paper-unit-bev",
        mask_params(Profile::Paper, UNIT_RANGE, &[4, 4]),
        boxes(&[vec![[1.5, 1.5, 0.0, 2.0, 2.0, 1.0, 0.0]]]),
    )
}

/// The same box with the strict rule and no margin.
pub fn mask_edges_strict_without_margin() -> CaseSpec {
    let mut p = mask_params(Profile::Paper, UNIT_RANGE, &[4, 4]);
    p.boundary = BoundaryRule::StrictWithMargin { margin: 0.0 };
    mask_case(
        "mask_edges_strict_without_margin",
        "As mask_edges_closed_paper with |u| < dx/2 (margin 0): only the centre cell (1.5, 1.5) counts",
        &["bev", "edge_exact"],
        "strict-no-margin-unit-bev",
        p,
        boxes(&[vec![[1.5, 1.5, 0.0, 2.0, 2.0, 1.0, 0.0]]]),
    )
}

/// Upstream anchor grid with cells on the edges.
pub fn mask_edges_anchor_grid_upstream() -> CaseSpec {
    mask_case(
        "mask_edges_anchor_grid_upstream",
        "Anchor grid {0, 1, 2, 3, 4}^2 over [0, 4]^2; box 2 x 2 at (2, 2): the points 1 and 3 are on its edges and count by the 1e-5 margin (9 cells)",
        &["upstream_profile", "bev", "edge_exact", "anchor_grid"],
        "upstream-unit-bev",
        mask_params(Profile::Upstream, UNIT_RANGE, &[5, 5]),
        boxes(&[vec![[2.0, 2.0, 0.0, 2.0, 2.0, 1.0, 0.0]]]),
    )
}

/// A square at 45 degrees through cell points, under the closed rule.
pub fn mask_rotated_45_closed_paper() -> CaseSpec {
    // 0.5 m voxel centres over [0, 4]^2: {0.25, 0.75, ..., 3.75}. A square of side sqrt(2)
    // at 45 degrees centred on (1.75, 1.75) has its corners at distance 1 along the axes
    // (points (0.75, 1.75), (2.75, 1.75), ...) and its edges through (1.25, 1.25), ....
    let s = std::f64::consts::SQRT_2;
    mask_case(
        "mask_rotated_45_closed_paper",
        "0.5 m voxel centres; square of side sqrt(2) at heading pi/4 centred on the cell (1.75, 1.75): its 4 corners and 4 edge points land on cell centres; decided exactly all 13 cells count, and the 8 corner and edge cells are f64_unstable (another cos/sin or evaluation order may round them out)",
        &["paper_profile", "bev", "rotated_45"],
        "paper-half-metre-bev",
        mask_params(Profile::Paper, UNIT_RANGE, &[8, 8]),
        boxes(&[vec![[1.75, 1.75, 0.0, s, s, 1.0, FRAC_PI_4]]]),
    )
}

/// The same square under the upstream rule on the same points.
pub fn mask_rotated_45_margin_upstream() -> CaseSpec {
    let s = std::f64::consts::SQRT_2;
    let mut p = mask_params(Profile::Upstream, UNIT_RANGE, &[8, 8]);
    p.positions = CellPositions::VoxelCentres;
    mask_case(
        "mask_rotated_45_margin_upstream",
        "As mask_rotated_45_closed_paper (voxel centres) with the upstream strict test and 1e-5 margin: every corner and edge point counts (13 cells)",
        &["upstream_profile", "bev", "rotated_45"],
        "upstream-margin-voxel-centres-bev",
        p,
        boxes(&[vec![[1.75, 1.75, 0.0, s, s, 1.0, FRAC_PI_4]]]),
    )
}

/// 3D: heights tested at voxel centres (paper) vs BEV repeated (upstream).
pub fn mask_volume_heights_paper() -> CaseSpec {
    mask_case(
        "mask_volume_heights_paper",
        "Z = 4 layers of 0.5 m over [-1, 1]; a box z in [-0.5, 0.5] covers the layer centres -0.25, 0.25 and, on its faces, none else",
        &["paper_profile", "volume"],
        "paper-volume",
        mask_params(Profile::Paper, UNIT_RANGE, &[4, 4, 4]),
        boxes(&[vec![[2.0, 2.0, 0.0, 2.0, 1.0, 1.0, 0.3]]]),
    )
}

/// The same box under upstream: the BEV mask repeated along Z.
pub fn mask_volume_repeated_upstream() -> CaseSpec {
    mask_case(
        "mask_volume_repeated_upstream",
        "As mask_volume_heights_paper under upstream (anchor grid 0, 4/3, 8/3, 4): heights ignored, the BEV mask repeated over Z = 4",
        &["upstream_profile", "volume", "anchor_grid"],
        "upstream-volume",
        mask_params(Profile::Upstream, UNIT_RANGE, &[4, 4, 4]),
        boxes(&[vec![[2.0, 2.0, 0.0, 2.0, 1.0, 1.0, 0.3]]]),
    )
}

/// Batch of two with padding rows.
pub fn mask_batch_with_padding() -> CaseSpec {
    mask_case(
        "mask_batch_with_padding",
        "N = 2: sample 0 has two boxes, sample 1 one box and an all-zero padding row",
        &[
            "upstream_profile",
            "bev",
            "batch",
            "padding_rows",
            "anchor_grid",
        ],
        "upstream-unit-bev",
        mask_params(Profile::Upstream, UNIT_RANGE, &[5, 5]),
        boxes(&[
            vec![
                [1.0, 1.0, 0.0, 1.5, 0.8, 1.0, 0.2],
                [3.0, 3.0, 0.0, 1.0, 1.0, 1.0, -1.0],
            ],
            vec![[2.5, 1.0, 0.0, 3.0, 1.2, 1.0, 2.0], [0.0; 7]],
        ]),
    )
}

/// No boxes.
pub fn mask_no_boxes() -> CaseSpec {
    mask_case(
        "mask_no_boxes",
        "M = 0: the mask is all zero",
        &["paper_profile", "bev", "no_boxes"],
        "paper-unit-bev",
        mask_params(Profile::Paper, UNIT_RANGE, &[4, 4]),
        Array3::zeros((1, 0, 7)),
    )
}

/// One box covering the whole range.
pub fn mask_covers_everything() -> CaseSpec {
    mask_case(
        "mask_covers_everything",
        "A 100 m box at 30 degrees around the range: every cell counts",
        &["paper_profile", "bev", "covers_everything"],
        "paper-unit-bev",
        mask_params(Profile::Paper, UNIT_RANGE, &[4, 4]),
        boxes(&[vec![[
            2.0,
            2.0,
            0.0,
            100.0,
            100.0,
            10.0,
            0.5235987755982988,
        ]]]),
    )
}

/// The KITTI range with random cars, both profiles.
pub fn mask_kitti_range_upstream() -> CaseSpec {
    let name = "mask_kitti_range_upstream";
    let mut rng = case_rng(name);
    mask_case(
        name,
        "The upstream range and rule on a coarse 38 x 36 anchor grid (1.6 m) with 6 random cars",
        &["upstream_profile", "bev", "anchor_grid", "generic_values"],
        "upstream-kitti-coarse",
        mask_params(Profile::Upstream, UPSTREAM_RANGE, &[38, 36]),
        random_cars(&mut rng, 1, 6, &UPSTREAM_RANGE),
    )
}

/// The paper profile on the same boxes.
pub fn mask_kitti_range_paper_volume() -> CaseSpec {
    let name = "mask_kitti_range_paper_volume";
    let mut rng = case_rng("mask_kitti_range_upstream");
    let mut p = mask_params(Profile::Paper, UPSTREAM_RANGE, &[5, 38, 36]);
    p.height = HeightRule::Inside3d;
    mask_case(
        name,
        "The same 6 cars (seed of mask_kitti_range_upstream) under the paper rule on a 5 x 38 x 36 voxel-centre grid with heights",
        &["paper_profile", "volume", "generic_values"],
        "paper-kitti-coarse-volume",
        p,
        random_cars(&mut rng, 1, 6, &UPSTREAM_RANGE),
    )
}

/// Every mask case.
pub fn mask_cases() -> Vec<CaseSpec> {
    vec![
        mask_edges_closed_paper(),
        mask_edges_strict_without_margin(),
        mask_edges_anchor_grid_upstream(),
        mask_rotated_45_closed_paper(),
        mask_rotated_45_margin_upstream(),
        mask_volume_heights_paper(),
        mask_volume_repeated_upstream(),
        mask_batch_with_padding(),
        mask_no_boxes(),
        mask_covers_everything(),
        mask_kitti_range_upstream(),
        mask_kitti_range_paper_volume(),
    ]
}

/// `fixtures/imitation_mask.json`.
pub fn mask_fixture() -> Result<FixtureFile> {
    build_fixture(
        &ImitationMaskOp,
        NOTES,
        MASK_TOLERANCE,
        MASK_TOLERANCE,
        mask_cases(),
    )
}

// ---------------------------------------------------------------------------------------
// The loss.

/// How a loss case fills its masks and LiDAR features.
#[derive(Clone, Copy)]
struct Fill {
    /// Probability (in 1/4) that a cell is foreground.
    fg_quarters: u64,
    /// Probability (in 1/4) that a LiDAR cell is empty in every channel.
    empty_quarters: u64,
    /// A LiDAR channel zeroed everywhere.
    zero_channel: Option<usize>,
}

const RANDOM_FILL: Fill = Fill {
    fg_quarters: 2,
    empty_quarters: 1,
    zero_channel: None,
};

/// One pair's tensors, drawn from `rng`.
#[allow(clippy::too_many_arguments)]
fn pair_inputs(
    rng: &mut SeededRng,
    inputs: &mut TensorMap,
    pair: &str,
    n: usize,
    c_in: usize,
    c_out: usize,
    spatial: &[usize],
    given_scale: bool,
    fill: Fill,
    values: Values,
) {
    let cells: usize = spatial.iter().product();
    let shape = |c: usize| {
        let mut s = vec![n, c];
        s.extend_from_slice(spatial);
        s
    };
    let mut mshape = vec![n];
    mshape.extend_from_slice(spatial);
    inputs.insert(
        format!("stereo_{pair}"),
        tensor(&shape(c_in), draw(rng, n * c_in * cells, -1.0, 1.0, values)),
    );
    inputs.insert(
        format!("weight_{pair}"),
        tensor(&[c_out, c_in], draw(rng, c_out * c_in, -0.1, 0.1, values)),
    );
    let bias: Vec<f64> = (0..c_out)
        .map(|_| {
            let m = 0.25 + 0.1 * c_in as f64 + draw(rng, 1, 0.0, 0.25, values)[0];
            if rng.below(2) == 0 {
                m
            } else {
                -m
            }
        })
        .collect();
    inputs.insert(format!("bias_{pair}"), tensor(&[c_out], bias));
    let mut lidar = draw(rng, n * c_out * cells, -1.0, 2.0, values);
    for nn in 0..n {
        for s in 0..cells {
            if rng.below(4) < fill.empty_quarters {
                for c in 0..c_out {
                    lidar[(nn * c_out + c) * cells + s] = 0.0;
                }
            }
        }
        if let Some(c) = fill.zero_channel {
            for s in 0..cells {
                lidar[(nn * c_out + c) * cells + s] = 0.0;
            }
        }
    }
    inputs.insert(format!("lidar_{pair}"), tensor(&shape(c_out), lidar));
    let fg: Vec<f64> = (0..n * cells)
        .map(|_| {
            if rng.below(4) < fill.fg_quarters {
                1.0
            } else {
                0.0
            }
        })
        .collect();
    inputs.insert(format!("fg_mask_{pair}"), tensor(&mshape, fg));
    if given_scale {
        inputs.insert(
            format!("scale_{pair}"),
            tensor(&[c_out], draw(rng, c_out, 0.5, 2.0, values)),
        );
    }
}

#[allow(clippy::too_many_arguments)]
fn loss_case(
    name: &'static str,
    comment: &str,
    flags: &[&'static str],
    group: &'static str,
    profile: Profile,
    relu: bool,
    n: usize,
    pairs: &[(&str, usize, usize, &[usize])],
    fill: Fill,
    values: Values,
) -> CaseSpec {
    let mut rng = case_rng(name);
    let mut set = ImitationSetParams::for_profile(profile);
    set.bev = set.bev.map(|b| ImitationParams { relu, ..b });
    set.volume = set.volume.map(|v| ImitationParams { relu, ..v });
    let mut inputs = TensorMap::new();
    for &(pair, c_in, c_out, spatial) in pairs {
        pair_inputs(
            &mut rng,
            &mut inputs,
            pair,
            n,
            c_in,
            c_out,
            spatial,
            profile == Profile::Upstream,
            fill,
            values,
        );
    }
    inputs.insert("d_loss".into(), ArrayD::from_elem(IxDyn(&[]), 1.0));
    spec(
        name,
        comment,
        flags,
        group,
        profile,
        serde_json::to_value(set).expect("params serialize"),
        inputs,
    )
}

const BEV: (&str, usize, usize, &[usize]) = ("bev", 3, 3, &[4, 5]);
const VOLUME: (&str, usize, usize, &[usize]) = ("volume", 2, 2, &[2, 3, 4]);

/// Both pairs, paper defaults.
pub fn loss_pair_set_paper() -> CaseSpec {
    loss_case(
        "loss_pair_set_paper",
        "bev (C 3 -> 3, 4 x 5) and volume (C 2 -> 2, 2 x 3 x 4), paper defaults, random masks and empty cells",
        &["paper_profile", "default_params", "pair_set", "bev", "volume", "empty_cells", "generic_values"],
        "paper",
        Profile::Paper,
        false,
        1,
        &[BEV, VOLUME],
        RANDOM_FILL,
        Values::Generic,
    )
}

/// Both pairs, upstream defaults.
pub fn loss_pair_set_upstream() -> CaseSpec {
    loss_case(
        "loss_pair_set_upstream",
        "As loss_pair_set_paper under the upstream defaults with given running scales (bev N_pos = 10 = the clamp, volume 12)",
        &["upstream_profile", "default_params", "pair_set", "bev", "volume", "empty_cells", "clamp_inactive", "generic_values"],
        "upstream",
        Profile::Upstream,
        false,
        1,
        &[BEV, VOLUME],
        RANDOM_FILL,
        Values::Generic,
    )
}

/// Empty mask, paper.
pub fn loss_empty_mask_paper() -> CaseSpec {
    loss_case(
        "loss_empty_mask_paper",
        "M_fg = 0 everywhere: N_pos = 0, loss 0 by definition, gradients 0",
        &["paper_profile", "bev", "empty_mask"],
        "paper",
        Profile::Paper,
        false,
        1,
        &[BEV],
        Fill {
            fg_quarters: 0,
            ..RANDOM_FILL
        },
        Values::Dyadic,
    )
}

/// Empty mask, upstream.
pub fn loss_empty_mask_upstream() -> CaseSpec {
    loss_case(
        "loss_empty_mask_upstream",
        "M_fg = 0 everywhere under upstream: 0 / max(0, 10) = 0, gradients 0",
        &["upstream_profile", "volume", "empty_mask"],
        "upstream",
        Profile::Upstream,
        false,
        1,
        &[VOLUME],
        Fill {
            fg_quarters: 0,
            ..RANDOM_FILL
        },
        Values::Dyadic,
    )
}

/// Full mask, paper.
pub fn loss_full_mask_paper() -> CaseSpec {
    loss_case(
        "loss_full_mask_paper",
        "Every cell foreground and non-empty: N_pos = all cells (24 volume + 20 bev)",
        &[
            "paper_profile",
            "pair_set",
            "bev",
            "volume",
            "full_mask",
            "generic_values",
        ],
        "paper",
        Profile::Paper,
        false,
        1,
        &[BEV, VOLUME],
        Fill {
            fg_quarters: 4,
            empty_quarters: 0,
            zero_channel: None,
        },
        Values::Generic,
    )
}

/// Full mask, upstream.
pub fn loss_full_mask_upstream() -> CaseSpec {
    loss_case(
        "loss_full_mask_upstream",
        "As loss_full_mask_paper under upstream (N_pos > 10)",
        &[
            "upstream_profile",
            "pair_set",
            "bev",
            "volume",
            "full_mask",
            "clamp_inactive",
            "generic_values",
        ],
        "upstream",
        Profile::Upstream,
        false,
        1,
        &[BEV, VOLUME],
        Fill {
            fg_quarters: 4,
            empty_quarters: 0,
            zero_channel: None,
        },
        Values::Generic,
    )
}

/// A zero LiDAR channel, paper scale.
pub fn loss_zero_channel_paper() -> CaseSpec {
    loss_case(
        "loss_zero_channel_paper",
        "LiDAR channel 1 is zero everywhere: its paper scale is 1 (defined), its target 0",
        &["paper_profile", "bev", "zero_channel", "empty_cells"],
        "paper",
        Profile::Paper,
        false,
        1,
        &[BEV],
        Fill {
            zero_channel: Some(1),
            ..RANDOM_FILL
        },
        Values::Dyadic,
    )
}

/// ReLU, paper.
pub fn loss_relu_paper() -> CaseSpec {
    loss_case(
        "loss_relu_paper",
        "Adapters with ReLU; every pre-activation at least 0.3 from 0 (some channels cut)",
        &[
            "paper_profile",
            "pair_set",
            "bev",
            "volume",
            "relu",
            "generic_values",
        ],
        "paper-relu",
        Profile::Paper,
        true,
        1,
        &[BEV, VOLUME],
        RANDOM_FILL,
        Values::Generic,
    )
}

/// ReLU, upstream.
pub fn loss_relu_upstream() -> CaseSpec {
    loss_case(
        "loss_relu_upstream",
        "As loss_relu_paper under upstream (bev N_pos = 4: clamped to 10)",
        &[
            "upstream_profile",
            "pair_set",
            "bev",
            "volume",
            "relu",
            "clamp_active",
            "generic_values",
        ],
        "upstream-relu",
        Profile::Upstream,
        true,
        1,
        &[BEV, VOLUME],
        RANDOM_FILL,
        Values::Generic,
    )
}

/// Upstream, N = 2, few positives.
pub fn loss_batch_clamp_upstream() -> CaseSpec {
    loss_case(
        "loss_batch_clamp_upstream",
        "N = 2 on a 2 x 3 map with few foreground cells: N_pos < 10 counts both samples, normaliser 10, divided by N = 2",
        &["upstream_profile", "bev", "batch", "clamp_active", "empty_cells"],
        "upstream",
        Profile::Upstream,
        false,
        2,
        &[("bev", 2, 2, &[2, 3])],
        Fill {
            fg_quarters: 1,
            ..RANDOM_FILL
        },
        Values::Dyadic,
    )
}

/// Paper, N = 2.
pub fn loss_batch_paper() -> CaseSpec {
    loss_case(
        "loss_batch_paper",
        "N = 2: N_pos and the paper scale over the whole batch, no division by N",
        &[
            "paper_profile",
            "volume",
            "batch",
            "empty_cells",
            "generic_values",
        ],
        "paper",
        Profile::Paper,
        false,
        2,
        &[VOLUME],
        RANDOM_FILL,
        Values::Generic,
    )
}

/// Every loss case.
pub fn loss_cases() -> Vec<CaseSpec> {
    vec![
        loss_pair_set_paper(),
        loss_pair_set_upstream(),
        loss_empty_mask_paper(),
        loss_empty_mask_upstream(),
        loss_full_mask_paper(),
        loss_full_mask_upstream(),
        loss_zero_channel_paper(),
        loss_relu_paper(),
        loss_relu_upstream(),
        loss_batch_clamp_upstream(),
        loss_batch_paper(),
    ]
}

/// `fixtures/imitation.json`.
pub fn loss_fixture() -> Result<FixtureFile> {
    build_fixture(&ImitationLossOp, NOTES, TOLERANCE, TOLERANCE, loss_cases())
}

// ---------------------------------------------------------------------------------------
// The running-scale step.

fn scale_case(
    name: &'static str,
    comment: &str,
    flags: &[&'static str],
    spatial: &[usize],
    c: usize,
    fg_cells: usize,
) -> CaseSpec {
    let mut rng = case_rng(name);
    let cells: usize = spatial.iter().product();
    let mut shape = vec![1, c];
    shape.extend_from_slice(spatial);
    let mut mshape = vec![1];
    mshape.extend_from_slice(spatial);
    // Every cell non-empty through channel 0; channel 1.. zero in every other cell.
    let mut lidar = rng.dyadic_vec(c * cells, -2.0, 2.0, 6);
    for s in 0..cells {
        if lidar[s] == 0.0 {
            lidar[s] = 1.0;
        }
        for ch in 1..c {
            if s % 2 == 1 {
                lidar[ch * cells + s] = 0.0;
            }
        }
    }
    let fg: Vec<f64> = (0..cells)
        .map(|s| if s < fg_cells { 1.0 } else { 0.0 })
        .collect();
    let mut inputs = TensorMap::new();
    inputs.insert(
        "scale".into(),
        Array1::from_vec(rng.dyadic_vec(c, 0.5, 2.0, 6)).into_dyn(),
    );
    inputs.insert("lidar".into(), tensor(&shape, lidar));
    inputs.insert("fg_mask".into(), tensor(&mshape, fg));
    let params = serde_json::to_value(ScaleUpdateParams::default()).expect("params serialize");
    spec(
        name,
        comment,
        flags,
        "upstream",
        Profile::Upstream,
        params,
        inputs,
    )
}

/// 11 positive cells.
pub fn scale_update_eleven_cells() -> CaseSpec {
    scale_case(
        "scale_update_eleven_cells",
        "11 positive cells (> 10): sigma <- 0.99 sigma + 0.01 mean|T|, zeros of positive cells included",
        &["upstream_profile", "default_params", "bev", "update"],
        &[3, 5],
        2,
        11,
    )
}

/// 10 positive cells.
pub fn scale_update_ten_cells() -> CaseSpec {
    scale_case(
        "scale_update_ten_cells",
        "Exactly 10 positive cells: no update (the rule is strictly more than 10)",
        &["upstream_profile", "default_params", "bev", "no_update"],
        &[3, 5],
        2,
        10,
    )
}

/// A 3D volume.
pub fn scale_update_volume() -> CaseSpec {
    scale_case(
        "scale_update_volume",
        "A 2 x 3 x 4 volume, 3 channels, 20 positive cells",
        &["upstream_profile", "default_params", "volume", "update"],
        &[2, 3, 4],
        3,
        20,
    )
}

/// Every scale-update case.
pub fn scale_update_cases() -> Vec<CaseSpec> {
    vec![
        scale_update_eleven_cells(),
        scale_update_ten_cells(),
        scale_update_volume(),
    ]
}

/// `fixtures/imitation_scale_update.json`.
pub fn scale_update_fixture() -> Result<FixtureFile> {
    build_fixture(
        &ImitationScaleUpdateOp,
        NOTES,
        TOLERANCE,
        TOLERANCE,
        scale_update_cases(),
    )
}
