//! Strategies of Eq. 4: the adapter, the foreground mask, the imitation loss and the
//! upstream running-scale step.

use ndarray::ArrayD;
use proptest::collection::vec;
use proptest::prelude::*;
use serde_json::json;

use super::{check_params, map_of, params_json, scalar, value, values, OpStrategy};
use crate::conformance::Sizes;
use crate::imitation::loss::{ImitationParams, ScaleRule, ScaleUpdateParams};
use crate::imitation::op::ImitationSetParams;
use crate::imitation_mask::ForegroundMaskParams;
use crate::profile::Profile;
use crate::registry::parse_params;
use crate::tensor::TensorMap;
use crate::Result;

/// `N, C, spatial…` with 2 or 3 spatial axes of 1–3 cells.
fn spatial(sizes: Sizes) -> impl Strategy<Value = Vec<usize>> {
    prop_oneof![vec(sizes.extent(1, 3), 2), vec(sizes.extent(1, 3), 3),]
}

fn shape(n: usize, c: usize, spatial: &[usize]) -> Vec<usize> {
    let mut s = vec![n, c];
    s.extend_from_slice(spatial);
    s
}

/// 0/1 values of `shape`.
fn mask(shape: Vec<usize>) -> impl Strategy<Value = ArrayD<f64>> {
    let len = shape.iter().product::<usize>();
    vec(prop_oneof![Just(1.0), Just(0.0)], len)
        .prop_map(move |d| ArrayD::from_shape_vec(ndarray::IxDyn(&shape), d).expect("shape"))
}

/// A LiDAR feature `(N, C, cells…)` whose cells are each empty (every channel 0) or
/// not, values in [−1, 2) with ties.
fn lidar(shape: Vec<usize>) -> impl Strategy<Value = ArrayD<f64>> {
    let cells: usize = shape[2..].iter().product::<usize>() * shape[0];
    (values(shape.clone(), -1.0, 2.0), vec(any::<bool>(), cells)).prop_map(move |(mut t, empty)| {
        let (n, c) = (shape[0], shape[1]);
        let per = cells / n;
        for b in 0..n {
            for s in 0..per {
                if empty[b * per + s] {
                    for ch in 0..c {
                        t.as_slice_mut().expect("standard layout")[(b * c + ch) * per + s] = 0.0;
                    }
                }
            }
        }
        t
    })
}

/// Eq. 4 (g), the 1×1 convolution: with and without ReLU; 2D or 3D features of 1–2
/// samples, 1–3 input and output channels; quarter-step values, so pre-activations
/// exactly 0 (the ReLU's kink) occur.
pub struct ImitationAdapterStrategy;

impl OpStrategy for ImitationAdapterStrategy {
    fn op(&self) -> &'static str {
        "imitation-adapter"
    }
    fn params(&self, profile: Profile, _sizes: Sizes) -> BoxedStrategy<serde_json::Value> {
        any::<bool>()
            .prop_map(move |relu| json!({"profile": profile.name(), "relu": relu}))
            .boxed()
    }
    fn inputs(&self, params: &serde_json::Value, sizes: Sizes) -> Result<BoxedStrategy<TensorMap>> {
        check_params(self.op(), params)?;
        Ok((
            sizes.extent(1, 2),
            sizes.extent(1, 3),
            sizes.extent(1, 3),
            spatial(sizes),
        )
            .prop_flat_map(|(n, c_in, c_out, sp)| {
                (
                    values(shape(n, c_in, &sp), -1.0, 1.0),
                    values(vec![c_out, c_in], -1.0, 1.0),
                    values(vec![c_out], -1.0, 1.0),
                    values(shape(n, c_out, &sp), -1.0, 1.0),
                )
            })
            .prop_map(|(f, w, b, d)| {
                map_of([("feature", f), ("weight", w), ("bias", b), ("d_adapted", d)])
            })
            .boxed())
    }
}

/// A box `(x, y, z, dx, dy, dz, heading)` inside the mask range [0, 4] × [−2, 2] ×
/// [−1, 1], on quarter steps (faces on cell centres and boundaries) or generic;
/// heading 0, ±π/2 or generic.
fn mask_box() -> impl Strategy<Value = [f64; 7]> {
    (
        value(0.0, 4.0),
        value(-2.0, 2.0),
        value(-1.0, 1.0),
        value(0.25, 3.0),
        value(0.25, 3.0),
        value(0.25, 2.0),
        prop_oneof![Just(0.0), Just(std::f64::consts::FRAC_PI_2), -3.1..3.1f64],
    )
        .prop_map(|(x, y, z, dx, dy, dz, r)| [x, y, z, dx, dy, dz, r])
}

/// Eq. 4 (M_fg): the profile's rules on a small range [0, 4] × [−2, 2] × [−1, 1] m with
/// a BEV grid `[Y, X]` or a volume grid `[Z, Y, X]` of 1–4 cells per axis; 1–2 samples
/// of 1–3 boxes (quarter-step faces: exactly on cell centres) and all-zero padding
/// rows.
pub struct ImitationMaskStrategy;

impl OpStrategy for ImitationMaskStrategy {
    fn op(&self) -> &'static str {
        "imitation-mask"
    }
    fn params(&self, profile: Profile, sizes: Sizes) -> BoxedStrategy<serde_json::Value> {
        prop_oneof![vec(sizes.extent(1, 4), 2), vec(sizes.extent(1, 4), 3),]
            .prop_map(move |grid| {
                let mut p = ForegroundMaskParams::for_profile(profile);
                p.range = [0.0, -2.0, -1.0, 4.0, 2.0, 1.0];
                p.grid = grid;
                params_json(&p)
            })
            .boxed()
    }
    fn inputs(&self, params: &serde_json::Value, sizes: Sizes) -> Result<BoxedStrategy<TensorMap>> {
        check_params(self.op(), params)?;
        Ok((sizes.extent(1, 2), sizes.extent(1, 3))
            .prop_flat_map(|(n, m)| {
                vec(prop_oneof![4 => mask_box(), 1 => Just([0.0; 7])], n * m).prop_map(
                    move |rows| {
                        let data: Vec<f64> = rows.into_iter().flatten().collect();
                        ArrayD::from_shape_vec(ndarray::IxDyn(&[n, m, 7]), data).expect("shape")
                    },
                )
            })
            .prop_map(|boxes| map_of([("boxes", boxes)]))
            .boxed())
    }
}

/// Eq. 4, the loss over the imitated pairs: the profile's rules for the BEV pair, the
/// volume pair or both, with or without ReLU; 1–2 samples, 1–3 channels in and out,
/// 1–3 cells per axis, LiDAR cells empty or not, foreground 0/1, the running scale
/// (upstream) positive.
pub struct ImitationStrategy;

impl OpStrategy for ImitationStrategy {
    fn op(&self) -> &'static str {
        "imitation"
    }
    fn params(&self, profile: Profile, _sizes: Sizes) -> BoxedStrategy<serde_json::Value> {
        (0usize..3, any::<bool>())
            .prop_map(move |(pairs, relu)| {
                let mut one = ImitationParams::for_profile(profile);
                one.relu = relu;
                let p = ImitationSetParams {
                    bev: (pairs != 1).then_some(one),
                    volume: (pairs != 0).then_some(one),
                };
                params_json(&p)
            })
            .boxed()
    }
    fn inputs(&self, params: &serde_json::Value, sizes: Sizes) -> Result<BoxedStrategy<TensorMap>> {
        check_params(self.op(), params)?;
        let p: ImitationSetParams = parse_params(params, "params")?;
        let pairs: Vec<(&'static str, usize, bool)> = [("bev", 2usize), ("volume", 3)]
            .into_iter()
            .filter_map(|(pair, axes)| {
                p.of(pair)
                    .map(|pp| (pair, axes, pp.scale == ScaleRule::Given))
            })
            .collect();
        Ok((
            sizes.extent(1, 2),
            vec(
                (
                    sizes.extent(1, 3),
                    sizes.extent(1, 3),
                    vec(sizes.extent(1, 3), 3),
                ),
                pairs.len(),
            ),
        )
            .prop_flat_map(move |(n, dims)| {
                let parts: Vec<BoxedStrategy<Vec<(String, ArrayD<f64>)>>> = pairs
                    .iter()
                    .zip(dims)
                    .map(|(&(pair, axes, given), (c_in, c_out, sp))| {
                        let sp = sp[..axes].to_vec();
                        (
                            values(shape(n, c_in, &sp), -1.0, 1.0),
                            values(vec![c_out, c_in], -1.0, 1.0),
                            values(vec![c_out], -1.0, 1.0),
                            lidar(shape(n, c_out, &sp)),
                            mask(std::iter::once(n).chain(sp.iter().copied()).collect()),
                            values(vec![c_out], 0.5, 2.0),
                        )
                            .prop_map(move |(f, w, b, l, m, s)| {
                                let mut v = vec![
                                    (format!("stereo_{pair}"), f),
                                    (format!("weight_{pair}"), w),
                                    (format!("bias_{pair}"), b),
                                    (format!("lidar_{pair}"), l),
                                    (format!("fg_mask_{pair}"), m),
                                ];
                                if given {
                                    v.push((format!("scale_{pair}"), s));
                                }
                                v
                            })
                            .boxed()
                    })
                    .collect();
                (parts, -2.0..2.0f64)
            })
            .prop_map(|(parts, d_loss)| {
                let mut map: TensorMap = parts.into_iter().flatten().collect();
                map.insert("d_loss".into(), scalar(d_loss));
                map
            })
            .boxed())
    }
}

/// The upstream running-scale step: momentum 0.99, 0.5, 0 or 1 and a threshold of 0–4
/// cells (so that "more than `min_cells`" is met exactly at its limit), 1–2 samples,
/// 1–3 channels, BEV or volume layout.
pub struct ImitationScaleUpdateStrategy;

impl OpStrategy for ImitationScaleUpdateStrategy {
    fn op(&self) -> &'static str {
        "imitation-scale-update"
    }
    fn params(&self, _profile: Profile, _sizes: Sizes) -> BoxedStrategy<serde_json::Value> {
        (
            prop_oneof![Just(0.99), Just(0.5), Just(0.0), Just(1.0)],
            0usize..=4,
        )
            .prop_map(|(momentum, min_cells)| {
                params_json(&ScaleUpdateParams {
                    momentum,
                    min_cells,
                })
            })
            .boxed()
    }
    fn inputs(&self, params: &serde_json::Value, sizes: Sizes) -> Result<BoxedStrategy<TensorMap>> {
        check_params(self.op(), params)?;
        Ok((sizes.extent(1, 2), sizes.extent(1, 3), spatial(sizes))
            .prop_flat_map(|(n, c, sp)| {
                let cells: Vec<usize> = std::iter::once(n).chain(sp.iter().copied()).collect();
                (
                    values(vec![c], 0.5, 2.0),
                    lidar(shape(n, c, &sp)),
                    mask(cells),
                )
            })
            .prop_map(|(s, l, m)| map_of([("scale", s), ("lidar", l), ("fg_mask", m)]))
            .boxed())
    }
}
