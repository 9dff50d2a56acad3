//! Strategies of the stereo-space and 3D-volume ops: the probability volume, Eq. 2
//! and the BEV merge (the plane sweep's is in the parent module).

use proptest::prelude::*;
use serde_json::json;

use super::{check_params, map_of, params_json, values, OpStrategy};
use crate::conformance::Sizes;
use crate::profile::Profile;
use crate::registry::parse_params;
use crate::sample_index::{AxisRule, DepthRule, PixelIndex, Validity, VolumeIndex};
use crate::tensor::TensorMap;
use crate::voxel_grid::{Frame, VoxelGrid};
use crate::voxel_resample::VoxelResampleParams;
use crate::Result;

/// Trilinear upsampling + softmax: scale factors 1–3 per axis, 1–2 samples, 1–3
/// levels, up to 3 × 3 pixels; logits with ties (quarter steps) and generic values.
pub struct ProbVolumeStrategy;

impl OpStrategy for ProbVolumeStrategy {
    fn op(&self) -> &'static str {
        "prob-volume"
    }
    fn params(&self, profile: Profile, sizes: Sizes) -> BoxedStrategy<serde_json::Value> {
        (sizes.extent(1, 3), sizes.extent(1, 3), sizes.extent(1, 3))
            .prop_map(move |(a, b, c)| json!({"profile": profile.name(), "scale": [a, b, c]}))
            .boxed()
    }
    fn inputs(&self, params: &serde_json::Value, sizes: Sizes) -> Result<BoxedStrategy<TensorMap>> {
        check_params(self.op(), params)?;
        let p: crate::prob_volume::ProbVolumeParams = parse_params(params, "params")?;
        let [sd, sh, sw] = p.scale;
        Ok((
            sizes.extent(1, 2),
            sizes.extent(1, 3),
            sizes.extent(1, 3),
            sizes.extent(1, 3),
        )
            .prop_flat_map(move |(n, d, h, w)| {
                let up = vec![n, d * sd, h * sh, w * sw];
                (
                    values(vec![n, d, h, w], -3.0, 3.0),
                    values(up.clone(), -1.0, 1.0),
                    values(up, -1.0, 1.0),
                )
            })
            .prop_map(|(cost, du, dp)| {
                map_of([
                    ("cost", cost),
                    ("d_upsampled_cost", du),
                    ("d_depth_probability", dp),
                ])
            })
            .boxed())
    }
}

/// Eq. 2 on small synthetic cameras. Paper: camera-frame grid of 1–3 voxels per axis
/// (0.5 m, 0.5 m, 0.75 m from (−1.5, −0.5, 1.25)), 1–4 stereo and probability levels
/// of 1 m from 2 m, `P_st` at 4× resolution. Upstream: LiDAR-frame grid of 1 m × 1 m ×
/// 2 m voxels from (1.5, −5.5, −3), align-corners rules over a 16 × 8 image and
/// [2, 4] m, the upstream validity mask. Inputs: 1–2 samples (one camera each: a
/// dyadic camera whose samples fall on nodes, or a generic one), 1–2 channels, feature
/// maps up to 4 × 8 (probability up to 8 × 16), depth extents from the rules.
pub struct VoxelResampleStrategy;

impl OpStrategy for VoxelResampleStrategy {
    fn op(&self) -> &'static str {
        "voxel-resample"
    }
    fn params(&self, profile: Profile, sizes: Sizes) -> BoxedStrategy<serde_json::Value> {
        (
            sizes.extent(1, 3),
            sizes.extent(1, 3),
            sizes.extent(1, 3),
            sizes.extent(1, 4),
            sizes.extent(1, 4),
        )
            .prop_map(move |(nx, ny, nz, d_st, d_p)| {
                let p = match profile {
                    Profile::Paper => VoxelResampleParams {
                        profile,
                        grid: VoxelGrid {
                            frame: Frame::Camera,
                            origin: [-1.5, -0.5, 1.25],
                            voxel_size: [0.5, 0.5, 0.75],
                            shape: [nx, ny, nz],
                        },
                        stereo: VolumeIndex {
                            u: AxisRule::affine(0.0, 1.0),
                            v: AxisRule::affine(0.0, 1.0),
                            depth: DepthRule::bins(2.0, 1.0, d_st),
                        },
                        semantic: PixelIndex {
                            u: AxisRule::affine(0.0, 1.0),
                            v: AxisRule::affine(0.0, 1.0),
                        },
                        probability: VolumeIndex {
                            u: AxisRule::affine(0.0, 0.25),
                            v: AxisRule::affine(0.0, 0.25),
                            depth: DepthRule::bins(2.0, 1.0, d_p),
                        },
                        validity: Validity::All,
                    },
                    Profile::Upstream => {
                        let u = AxisRule::AlignCorners { lo: 0.0, hi: 15.0 };
                        let v = AxisRule::AlignCorners { lo: 0.0, hi: 7.0 };
                        let depth = DepthRule::AlignCorners { lo: 2.0, hi: 4.0 };
                        VoxelResampleParams {
                            profile,
                            grid: VoxelGrid {
                                frame: Frame::Lidar,
                                origin: [1.5, -2.5, -3.0],
                                voxel_size: [1.0, 1.0, 2.0],
                                shape: [nx, ny, nz],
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
                };
                params_json(&p)
            })
            .boxed()
    }
    fn inputs(&self, params: &serde_json::Value, sizes: Sizes) -> Result<BoxedStrategy<TensorMap>> {
        let p: VoxelResampleParams = parse_params(params, "params")?;
        p.validate()?;
        let levels = |rule: &DepthRule| match rule {
            DepthRule::Bins { levels } => Some(levels.count),
            DepthRule::AlignCorners { .. } => None,
        };
        let (fixed_st, fixed_p) = (levels(&p.stereo.depth), levels(&p.probability.depth));
        let (n_z, n_y, n_x) = p.grid.layout_dims();
        let upstream = p.profile == Profile::Upstream;
        Ok((
            sizes.extent(1, 2),
            sizes.extent(1, 2),
            sizes.extent(1, 2),
            (sizes.extent(1, 4), sizes.extent(2, 8)),
            (sizes.extent(1, 4), sizes.extent(2, 8)),
            (sizes.extent(1, 8), sizes.extent(2, 16)),
            (sizes.extent(2, 4), sizes.extent(2, 4)),
        )
            .prop_flat_map(
                move |(n, c_st, c_sem, (h_st, w_st), (h_sem, w_sem), (h_p, w_p), (ds, dp))| {
                    let d_st = fixed_st.unwrap_or(ds);
                    let d_p = fixed_p.unwrap_or(dp);
                    (
                        values(vec![n, c_st, d_st, h_st, w_st], -1.0, 1.0),
                        values(vec![n, c_sem, h_sem, w_sem], -1.0, 1.0),
                        values(vec![n, d_p, h_p, w_p], 0.0, 1.0),
                        values(vec![n, c_st + c_sem, n_z, n_y, n_x], -1.0, 1.0),
                        proptest::collection::vec(camera(upstream), n),
                    )
                },
            )
            .prop_map(|(stereo, semantic, prob, d_volume, cameras)| {
                let n = cameras.len();
                let proj = ndarray::Array3::from_shape_fn((n, 3, 4), |(b, r, c)| cameras[b][r][c]);
                map_of([
                    ("stereo_volume", stereo),
                    ("semantic_feature", semantic),
                    ("depth_probability", prob),
                    ("d_volume_3d", d_volume),
                    ("projection", proj.into_dyn()),
                ])
            })
            .boxed())
    }
}

/// A 3 × 4 camera: dyadic (focal 4 or 2, principal point on a node; samples land on
/// nodes, cell faces and the borders) or with a generic focal, principal point and
/// translation column. Upstream cameras are in image pixels of a 16 × 8 image; paper
/// cameras are K_F of a 4 × 8 feature map.
fn camera(upstream: bool) -> impl Strategy<Value = [[f64; 4]; 3]> {
    let (cx, cy) = if upstream { (8.0, 4.0) } else { (4.0, 2.0) };
    prop_oneof![
        (prop_oneof![Just(4.0), Just(2.0)], 0i32..=2, 0i32..=2).prop_map(move |(f, i, j)| [
            [f, 0.0, cx + f64::from(i) - 1.0, 0.0],
            [0.0, f, cy + f64::from(j) - 1.0, 0.0],
            [0.0, 0.0, 1.0, 0.0],
        ]),
        (
            2.0..6.0f64,
            -1.0..1.0f64,
            -1.0..1.0f64,
            -0.5..0.5f64,
            0.0..0.01f64
        )
            .prop_map(move |(f, dx, dy, t, tz)| [
                [f, 0.0, cx + dx, t],
                [0.0, f, cy + dy, t / 8.0],
                [0.0, 0.0, 1.0, tz],
            ]),
    ]
}

/// Height pooling + channel-major merge: vertical axis 2, 3 or 4, factor 1–3; 1–2
/// samples, 1–2 channels, extents 1–4 with the vertical one at least the factor (and
/// not always a multiple of it).
pub struct BevStrategy;

impl OpStrategy for BevStrategy {
    fn op(&self) -> &'static str {
        "bev"
    }
    fn params(&self, profile: Profile, sizes: Sizes) -> BoxedStrategy<serde_json::Value> {
        (2usize..=4, sizes.extent(1, 3))
            .prop_map(move |(axis, factor)| {
                json!({"profile": profile.name(), "vertical_axis": axis, "factor": factor})
            })
            .boxed()
    }
    fn inputs(&self, params: &serde_json::Value, sizes: Sizes) -> Result<BoxedStrategy<TensorMap>> {
        let p: crate::bev::BevParams = parse_params(params, "params")?;
        p.validate()?;
        let (axis, factor) = (p.vertical_axis, p.factor);
        Ok((
            sizes.extent(1, 2),
            sizes.extent(1, 2),
            [sizes.extent(1, 3), sizes.extent(1, 3), sizes.extent(1, 3)],
            0usize..=2,
        )
            .prop_flat_map(move |(n, c, extents, extra)| {
                let mut shape = vec![n, c, extents[0], extents[1], extents[2]];
                shape[axis] = factor * (1 + extents[axis - 2] % 2) + extra.min(factor - 1);
                let pooled = shape[axis] / factor;
                let rest: Vec<usize> = (2..5).filter(|&a| a != axis).map(|a| shape[a]).collect();
                (
                    values(shape, -1.0, 1.0),
                    values(vec![n, c * pooled, rest[0], rest[1]], -1.0, 1.0),
                )
            })
            .prop_map(|(volume, d_bev)| map_of([("volume", volume), ("d_bev", d_bev)]))
            .boxed())
    }
}
