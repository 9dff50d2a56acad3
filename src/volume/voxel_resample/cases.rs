//! Golden cases for Eq. 2, stereo space to 3D volume (`fixtures/voxel_resample.json`).
//!
//! Each public function is one case. Cameras and grids are small and synthetic unless
//! the case says `kitti_calibration`; the exact cases use dyadic projections, voxel
//! centres and values so that sample positions land exactly on nodes and limits.

use crate::cases::{build_fixture, case_rng, CaseSpec};
use crate::fixtures::FixtureFile;
use crate::profile::Profile;
use crate::rng::SeededRng;
use crate::tensor::{from_flat, to_dyn, TensorMap};
use crate::voxel_grid::{Frame, VoxelGrid};
use crate::voxel_resample::op::{
    cropped_p2, projection_tensor, VoxelResampleOp, KITTI_CROP_TOP, TOLERANCE,
};
use crate::voxel_resample::{
    AxisRule, DepthRule, PixelIndex, Validity, VolumeIndex, VoxelResampleParams,
};
use crate::Result;

/// Every flag used in `voxel_resample.json`, defined once.
pub const NOTES: &[(&str, &str)] = &[
    ("paper_profile", "Paper index rules: (u, v) from K_F in feature pixels (Affine), depth index (z - z_min)/v_d (Bins, offset 0); every voxel counts."),
    ("upstream_profile", "Upstream index rules: grid_sample(align_corners=True) normalisation by the full image size and the depth range; upstream validity mask."),
    ("default_rules", "The profile's default index rules, depth range and validity (KITTI sizes), on a small sub-grid and tiny tensors."),
    ("kitti_calibration", "The projection is a real KITTI P2 (cropped by 55 rows) or its K_F."),
    ("feature_intrinsics", "Non-trivial K_F: stride 4, cropped principal point, non-zero translation column (h2 != z)."),
    ("node_exact", "Some voxels sample exactly at grid nodes on every axis: the value is the stored one."),
    ("integer_position", "Some sample indices are exact integers on at least one axis (on a cell face): the floor + 1 tap has weight 0."),
    ("border_partial", "Some samples fall within one node outside a tensor on some axis: zero padding gives a partial value."),
    ("outside", "Some samples fall more than one node outside a tensor: that tensor contributes exactly 0."),
    ("first_depth_bin", "Some voxels sample exactly the first depth level (index 0)."),
    ("last_depth_bin", "Some voxels sample exactly the last depth level (index D - 1)."),
    ("validity_limit", "Some voxels sit exactly on the upstream validity limits u = width, v = height, z_n = -1 or +1 (valid: closed intervals)."),
    ("valid_outside_image", "Some voxels count (u <= width) yet sample beyond the last node of a tensor (u > W_img - 1): partial or zero values."),
    ("invalid_voxels", "Some voxels are rejected by the validity rule: exactly 0 in every channel, no gradient."),
    ("all_invalid", "Every voxel is rejected: volume_3d and every gradient are exactly 0."),
    ("batch", "N = 2 with a different projection per sample."),
    ("dyadic_values", "Tensors and cotangents are multiples of 2^-8: sums of few products are exact."),
    ("generic_values", "Tensors and cotangents are generic f64."),
];

#[derive(Clone, Copy)]
enum Values {
    Dyadic,
    Generic,
}

fn draw(
    rng: &mut SeededRng,
    shape: &[usize],
    values: Values,
    lo: f64,
    hi: f64,
) -> ndarray::ArrayD<f64> {
    let len = shape.iter().product();
    let data = match values {
        Values::Dyadic => rng.dyadic_vec(len, lo, hi, 8),
        Values::Generic => rng.uniform_vec(len, lo, hi),
    };
    from_flat(shape, data).expect("shape matches length")
}

/// Extents of the three sampled tensors (channels, then spatial).
struct Shapes {
    stereo: [usize; 4],
    semantic: [usize; 3],
    probability: [usize; 3],
}

#[allow(clippy::too_many_arguments)]
fn case(
    name: &'static str,
    comment: &str,
    flags: &[&'static str],
    group: &'static str,
    p: VoxelResampleParams,
    s: Shapes,
    projections: &[[[f64; 4]; 3]],
    values: Values,
) -> CaseSpec {
    let mut rng = case_rng(name);
    let n = projections.len();
    let [c_st, d_st, h_st, w_st] = s.stereo;
    let [c_sem, h_sem, w_sem] = s.semantic;
    let [d_p, h_p, w_p] = s.probability;
    let (n_z, n_y, n_x) = p.grid.layout_dims();
    let mut inputs = TensorMap::new();
    inputs.insert(
        "stereo_volume".into(),
        draw(&mut rng, &[n, c_st, d_st, h_st, w_st], values, -1.0, 1.0),
    );
    inputs.insert(
        "semantic_feature".into(),
        draw(&mut rng, &[n, c_sem, h_sem, w_sem], values, -1.0, 1.0),
    );
    inputs.insert(
        "depth_probability".into(),
        draw(&mut rng, &[n, d_p, h_p, w_p], values, 0.0, 1.0),
    );
    inputs.insert(
        "d_volume_3d".into(),
        draw(
            &mut rng,
            &[n, c_st + c_sem, n_z, n_y, n_x],
            values,
            -1.0,
            1.0,
        ),
    );
    let mut proj = ndarray::Array3::zeros((n, 3, 4));
    for (b, m) in projections.iter().enumerate() {
        proj.slice_mut(ndarray::s![b, .., ..])
            .assign(&projection_tensor(m, 1).slice(ndarray::s![0, .., ..]));
    }
    inputs.insert("projection".into(), to_dyn(proj));
    CaseSpec {
        name,
        comment: comment.to_string(),
        flags: flags.to_vec(),
        group,
        profile: p.profile,
        params: serde_json::to_value(p).expect("params serialize"),
        inputs,
    }
}

/// A small synthetic camera: 24 x 8 image after a 2-row crop, focal 32 px, translation
/// column (2, 0.25, 0.005); K_F at stride 4.
pub const MINI_P2_CROPPED: [[f64; 4]; 3] = [
    [32.0, 0.0, 11.5, 2.0],
    [0.0, 32.0, 4.25, 0.24],
    [0.0, 0.0, 1.0, 0.005],
];

fn mini_k_f() -> [[f64; 4]; 3] {
    let mut k = MINI_P2_CROPPED;
    for r in 0..2 {
        for c in 0..4 {
            k[r][c] /= 4.0;
        }
    }
    k
}

fn paper_mini_params(grid: VoxelGrid) -> VoxelResampleParams {
    VoxelResampleParams {
        profile: Profile::Paper,
        grid,
        stereo: VolumeIndex {
            u: AxisRule::affine(0.0, 1.0),
            v: AxisRule::affine(0.0, 1.0),
            depth: DepthRule::bins(2.0, 1.0, 4),
        },
        semantic: PixelIndex {
            u: AxisRule::affine(0.0, 1.0),
            v: AxisRule::affine(0.0, 1.0),
        },
        probability: VolumeIndex {
            u: AxisRule::affine(0.0, 0.25),
            v: AxisRule::affine(0.0, 0.25),
            depth: DepthRule::bins(2.0, 1.0, 4),
        },
        validity: Validity::All,
    }
}

fn mini_grid() -> VoxelGrid {
    VoxelGrid {
        frame: Frame::Camera,
        origin: [-1.5, -0.5, 1.25],
        voxel_size: [0.5, 0.5, 0.75],
        shape: [6, 2, 7],
    }
}

/// Paper rules with a stride-4 K_F of a cropped camera; depths before the first and
/// beyond the last level.
pub fn paper_feature_intrinsics_stride4() -> CaseSpec {
    case(
        "paper_feature_intrinsics_stride4",
        "Paper rules, K_F = cropped P2 / 4 (principal point (2.875, 1.0625), h2 = z + 0.005); depths 1.625..6.125 m over levels 2..5 m",
        &["paper_profile", "feature_intrinsics", "border_partial", "outside", "generic_values"],
        "paper-mini",
        paper_mini_params(mini_grid()),
        Shapes { stereo: [2, 4, 2, 6], semantic: [2, 2, 6], probability: [4, 8, 24] },
        &[mini_k_f()],
        Values::Generic,
    )
}

/// The same rules, two samples with different cameras.
pub fn paper_batch_of_two_cameras() -> CaseSpec {
    let mut other = mini_k_f();
    other[0][2] += 0.75; // principal point moved right by 3 image px
    other[0][0] *= 1.25;
    case(
        "paper_batch_of_two_cameras",
        "As the stride-4 case with N = 2; the second K_F has focal x 1.25 times and c_x + 0.75 feature px",
        &["paper_profile", "feature_intrinsics", "batch", "border_partial", "outside", "generic_values"],
        "paper-mini",
        paper_mini_params(mini_grid()),
        Shapes { stereo: [2, 4, 2, 6], semantic: [2, 2, 6], probability: [4, 8, 24] },
        &[mini_k_f(), other],
        Values::Generic,
    )
}

/// Dyadic camera and grid: at z = 2 every sample is on a node.
pub fn paper_samples_on_nodes_first_and_last_level() -> CaseSpec {
    let grid = VoxelGrid {
        frame: Frame::Camera,
        origin: [-2.0, -1.0, 1.0],
        voxel_size: [1.0, 1.0, 2.0],
        shape: [4, 2, 2],
    };
    let p = VoxelResampleParams {
        profile: Profile::Paper,
        grid,
        stereo: VolumeIndex {
            u: AxisRule::affine(0.0, 1.0),
            v: AxisRule::affine(0.0, 1.0),
            depth: DepthRule::bins(2.0, 2.0, 2),
        },
        semantic: PixelIndex {
            u: AxisRule::affine(0.0, 1.0),
            v: AxisRule::affine(0.0, 1.0),
        },
        probability: VolumeIndex {
            u: AxisRule::affine(0.0, 0.5),
            v: AxisRule::affine(0.0, 0.5),
            depth: DepthRule::bins(2.0, 1.0, 3),
        },
        validity: Validity::All,
    };
    case(
        "paper_samples_on_nodes_first_and_last_level",
        "K = [[4,0,4,0],[0,4,2,0],[0,0,1,0]], z in {2, 4}: at z = 2, u in {1,3,5,7}, v in {1,3} (last column and row), depth index 0; at z = 4 the last level, half-integer u, v",
        &["paper_profile", "node_exact", "integer_position", "first_depth_bin", "last_depth_bin", "dyadic_values"],
        "paper-nodes",
        p,
        Shapes { stereo: [2, 2, 4, 8], semantic: [1, 4, 8], probability: [3, 8, 16] },
        &[[[4.0, 0.0, 4.0, 0.0], [0.0, 4.0, 2.0, 0.0], [0.0, 0.0, 1.0, 0.0]]],
        Values::Dyadic,
    )
}

fn upstream_limits_params() -> VoxelResampleParams {
    let u = AxisRule::AlignCorners { lo: 0.0, hi: 15.0 };
    let v = AxisRule::AlignCorners { lo: 0.0, hi: 7.0 };
    let depth = DepthRule::AlignCorners { lo: 2.0, hi: 4.0 };
    VoxelResampleParams {
        profile: Profile::Upstream,
        grid: VoxelGrid {
            frame: Frame::Lidar,
            origin: [1.5, -5.5, -3.0],
            voxel_size: [1.0, 1.0, 2.0],
            shape: [4, 11, 2],
        },
        stereo: VolumeIndex { u, v, depth },
        semantic: PixelIndex { u, v },
        probability: VolumeIndex { u, v, depth },
        validity: Validity::Upstream {
            width: 16.0,
            height: 8.0,
            z_lo: 2.0,
            z_hi: 4.0,
        },
    }
}

/// Exactly on the validity limits, with a 16 x 8 image.
pub fn upstream_exactly_on_validity_limits() -> CaseSpec {
    case(
        "upstream_exactly_on_validity_limits",
        "16 x 8 image, P = [[4,0,8,0],[0,4,4,0],[0,0,1,0]], LiDAR grid x in {2,3,4,5}: at z = 2, u = 16 and 0, v = 8 (valid); z = 4 has z_n = 1 (valid), z = 5 is not",
        &[
            "upstream_profile",
            "validity_limit",
            "valid_outside_image",
            "invalid_voxels",
            "first_depth_bin",
            "last_depth_bin",
            "integer_position",
            "border_partial",
            "outside",
            "dyadic_values",
        ],
        "upstream-limits",
        upstream_limits_params(),
        Shapes { stereo: [2, 3, 2, 4], semantic: [2, 2, 4], probability: [6, 8, 16] },
        &[[[4.0, 0.0, 8.0, 0.0], [0.0, 4.0, 4.0, 0.0], [0.0, 0.0, 1.0, 0.0]]],
        Values::Dyadic,
    )
}

/// A camera that sees none of the grid.
pub fn upstream_every_voxel_invalid() -> CaseSpec {
    case(
        "upstream_every_voxel_invalid",
        "As the limits case with the principal point moved to u = 100: every voxel has u > 16",
        &[
            "upstream_profile",
            "all_invalid",
            "invalid_voxels",
            "dyadic_values",
        ],
        "upstream-limits",
        upstream_limits_params(),
        Shapes {
            stereo: [2, 3, 2, 4],
            semantic: [2, 2, 4],
            probability: [6, 8, 16],
        },
        &[[
            [4.0, 0.0, 100.0, 0.0],
            [0.0, 4.0, 4.0, 0.0],
            [0.0, 0.0, 1.0, 0.0],
        ]],
        Values::Dyadic,
    )
}

/// The upstream defaults with KITTI's P2 on a small sub-grid.
pub fn upstream_defaults_kitti_subgrid() -> CaseSpec {
    let mut p = VoxelResampleParams::for_profile(Profile::Upstream);
    p.grid = VoxelGrid {
        frame: Frame::Lidar,
        origin: [2.0, -0.6, -0.2],
        voxel_size: [0.2, 0.2, 0.2],
        shape: [3, 6, 2],
    };
    case(
        "upstream_defaults_kitti_subgrid",
        "Upstream defaults (normalised by 1248 x 320 and [2, 59.6] m, valid u <= 1242, v <= 375) with KITTI P2 cropped by 55 rows, first 3 depth voxels (2.1, 2.3, 2.5 m)",
        &["upstream_profile", "default_rules", "kitti_calibration", "generic_values"],
        "upstream-defaults",
        p,
        Shapes { stereo: [1, 3, 2, 4], semantic: [1, 2, 4], probability: [4, 2, 4] },
        &[cropped_p2(KITTI_CROP_TOP)],
        Values::Generic,
    )
}

/// The upstream defaults below the crop: voxels projecting into crop rows 314 to 378,
/// valid up to row 375 (the original image height upstream's `image_shape` carries), with
/// the stereo volume and the semantic feature at quarter resolution (80 rows): in the band
/// 320 < v < 319 · 80/79 the bilinear sample still reaches their last row.
pub fn upstream_band_below_row_320() -> CaseSpec {
    let mut p = VoxelResampleParams::for_profile(Profile::Upstream);
    p.grid = VoxelGrid {
        frame: Frame::Lidar,
        origin: [10.0, -0.2, -3.7],
        voxel_size: [0.2, 0.2, 0.1],
        shape: [1, 2, 10],
    };
    case(
        "upstream_band_below_row_320",
        "Upstream defaults with KITTI P2 cropped by 55 rows, voxels at 10.1 m projecting to crop rows v = 314 .. 378: valid for v <= 375 (original image height), invalid beyond; the 80-row tensors are still reached at v = 321.4",
        &["upstream_profile", "default_rules", "kitti_calibration", "valid_outside_image", "invalid_voxels", "border_partial", "outside", "generic_values"],
        "upstream-band-below-crop",
        p,
        Shapes { stereo: [2, 2, 80, 4], semantic: [2, 80, 4], probability: [4, 2, 4] },
        &[cropped_p2(KITTI_CROP_TOP)],
        Values::Generic,
    )
}

/// The paper defaults (72 and 288 levels) with KITTI's K_F on a small sub-grid.
pub fn paper_defaults_kitti_subgrid() -> CaseSpec {
    let mut p = VoxelResampleParams::for_profile(Profile::Paper);
    p.grid = VoxelGrid {
        frame: Frame::Camera,
        origin: [-0.2, 0.0, 58.8],
        voxel_size: [0.2, 0.2, 0.2],
        shape: [2, 2, 3],
    };
    // Move K_F's principal point so that the far sub-grid lands in tiny tensors.
    let mut k = crate::voxel_resample::op::feature_projection(KITTI_CROP_TOP, 4.0);
    k[0][2] = 0.5;
    k[1][2] = 0.3;
    case(
        "paper_defaults_kitti_subgrid",
        "Paper defaults (72 levels of 0.8 m, 288 of 0.2 m, P_st at 4x K_F) with KITTI K_F, principal point moved to (0.5, 0.3) feature px, depths 58.9..59.3 m (beyond the last 0.8 m level)",
        &["paper_profile", "default_rules", "kitti_calibration", "feature_intrinsics", "border_partial", "outside", "generic_values"],
        "paper-defaults",
        p,
        Shapes { stereo: [1, 72, 2, 3], semantic: [1, 2, 3], probability: [288, 2, 3] },
        &[k],
        Values::Generic,
    )
}

/// Every case, in file order.
pub fn all_cases() -> Vec<CaseSpec> {
    vec![
        paper_feature_intrinsics_stride4(),
        paper_batch_of_two_cameras(),
        paper_samples_on_nodes_first_and_last_level(),
        paper_defaults_kitti_subgrid(),
        upstream_exactly_on_validity_limits(),
        upstream_every_voxel_invalid(),
        upstream_defaults_kitti_subgrid(),
        upstream_band_below_row_320(),
    ]
}

/// `fixtures/voxel_resample.json`.
pub fn fixture() -> Result<FixtureFile> {
    build_fixture(&VoxelResampleOp, NOTES, TOLERANCE, TOLERANCE, all_cases())
}
