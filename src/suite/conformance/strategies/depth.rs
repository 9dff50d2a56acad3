//! Strategies of the depth estimate (supp. Eq. S4) and the depth metrics (supp.
//! Table 4); the depth loss's is in the parent module.

use ndarray::ArrayD;
use proptest::collection::vec;
use proptest::prelude::*;

use super::{check_params, map_of, params_json, value, values, OpStrategy};
use crate::conformance::Sizes;
use crate::depth_estimate::{DepthEstimateParams, WindowRule};
use crate::depth_metrics::DepthMetricsParams;
use crate::profile::Profile;
use crate::registry::parse_params;
use crate::tensor::TensorMap;
use crate::Result;

/// Soft-argmin depth: the profile's bins (offset included) cut to 1–6 levels of 1 m,
/// the profile's window rule with a window of 1–5 (odd when centred; at most D for
/// the best sum); logits with quarter-step ties (argmax and best-sum ties).
pub struct DepthEstimateStrategy;

impl OpStrategy for DepthEstimateStrategy {
    fn op(&self) -> &'static str {
        "depth-estimate"
    }
    fn params(&self, profile: Profile, sizes: Sizes) -> BoxedStrategy<serde_json::Value> {
        (sizes.extent(1, 6), 0usize..3)
            .prop_map(move |(d, w)| {
                let mut p = DepthEstimateParams::for_profile(profile);
                p.depth_bins.count = d;
                p.depth_bins.v_d = 1.0;
                p.window = match p.window_rule {
                    WindowRule::CentredOnArgmax => 2 * w + 1,
                    WindowRule::BestSum => (w + 1).min(d),
                };
                params_json(&p)
            })
            .boxed()
    }
    fn inputs(&self, params: &serde_json::Value, sizes: Sizes) -> Result<BoxedStrategy<TensorMap>> {
        check_params(self.op(), params)?;
        let p: DepthEstimateParams = parse_params(params, "params")?;
        let d = p.depth_bins.count;
        Ok((sizes.extent(1, 2), sizes.extent(1, 3), sizes.extent(1, 3))
            .prop_flat_map(move |(n, h, w)| {
                (
                    values(vec![n, d, h, w], -4.0, 4.0),
                    values(vec![n, h, w], -1.0, 1.0),
                )
            })
            .prop_map(|(cost, g)| map_of([("cost", cost), ("d_depth_global", g)]))
            .boxed())
    }
}

/// Depth metrics over a 2–40 m valid range: the profile's median rule, a per-box
/// minimum of 1–3 points; ground truth 0 (no point), at the range's ends or inside;
/// predictions off by exactly a threshold's neighbourhood (quarter steps) or
/// generically; box ids 0–3.
pub struct DepthMetricsStrategy;

impl OpStrategy for DepthMetricsStrategy {
    fn op(&self) -> &'static str {
        "depth-metrics"
    }
    fn params(&self, profile: Profile, _sizes: Sizes) -> BoxedStrategy<serde_json::Value> {
        (1usize..=3)
            .prop_map(move |k| {
                let mut p = DepthMetricsParams::for_profile(profile);
                p.valid_min = 2.0;
                p.valid_max = 40.0;
                p.box_min_points = k;
                params_json(&p)
            })
            .boxed()
    }
    fn inputs(&self, params: &serde_json::Value, sizes: Sizes) -> Result<BoxedStrategy<TensorMap>> {
        check_params(self.op(), params)?;
        let p: DepthMetricsParams = parse_params(params, "params")?;
        let (lo, hi) = (p.valid_min, p.valid_max);
        let pixel = (
            prop_oneof![Just(0.0), Just(lo), Just(hi), value(2.0, 40.0), lo..hi],
            prop_oneof![value(-2.0, 2.0), -2.0..2.0f64],
            0u32..4,
        );
        Ok((sizes.extent(1, 2), sizes.extent(1, 3), sizes.extent(1, 4))
            .prop_flat_map(move |(n, h, w)| (Just([n, h, w]), vec(pixel.clone(), n * h * w)))
            .prop_map(|(shape, px)| {
                let t = |f: &dyn Fn(&(f64, f64, u32)) -> f64| {
                    ArrayD::from_shape_vec(ndarray::IxDyn(&shape), px.iter().map(f).collect())
                        .expect("shape")
                };
                let gt = t(&|&(g, _, _)| g);
                let pred = t(&|&(g, e, _)| if g > 0.0 { (g + e).max(0.5) } else { 20.0 + e });
                let ids = t(&|&(_, _, b)| f64::from(b));
                map_of([("depth_pred", pred), ("depth_gt", gt), ("box_id", ids)])
            })
            .boxed())
    }
}
