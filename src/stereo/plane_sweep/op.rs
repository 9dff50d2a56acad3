//! Registry adapter for Eq. 1 ([`crate::plane_sweep`]): tensor names, JSON parameters,
//! example inputs.

use ndarray::{Array1, Array4, Ix1, Ix4, Ix5};

use crate::float32::F32Judgement;
use crate::gradcheck::Tolerance;
use crate::plane_sweep::{backward, f32_model, forward, PlaneSweepParams};
use crate::profile::Profile;
use crate::registry::{parse_params, ExampleSize, Inputs, Op, OpInfo, TensorDoc};
use crate::rng::SeededRng;
use crate::tensor::{to_dyn, views_of, TensorMap, TensorViews};
use crate::{Error, Result};

/// Eq. 1 in the registry.
pub struct PlaneSweepOp;

/// `f·L` used for paper-sized example inputs: a typical KITTI calibration,
/// `|P2[0,3] − P3[0,3]|` ≈ 384.38 px (f ≈ 721.54 px, L ≈ 0.53 m).
pub const KITTI_FOCAL_BASELINE: f64 = 384.38;

/// The KITTI input size the paper trains with (crop of the upper part), image pixels.
pub const PAPER_IMAGE_SIZE: (usize, usize) = (320, 1248);

/// Tolerance for f64 candidates: a sample is `w0·a + w1·b`; an implementation that
/// evaluates it as `a + λ(b − a)` differs by a few ulp, and gradients are sums of at
/// most `D · W/k` such terms.
pub const TOLERANCE: Tolerance = Tolerance::new(1e-12, 1e-12);

/// The tensors of [`PlaneSweepOp`].
const PLANE_SWEEP_TENSORS: &[TensorDoc] = &[
    TensorDoc::input("feat_left", "(N, C, H, W)", "left feature F_L"),
    TensorDoc::input("feat_right", "(N, C, H, W)", "right feature F_R"),
    TensorDoc::fixed_input("focal_baseline", "(N)", "f·L per sample, image pixels, > 0"),
    TensorDoc::cotangent(
        "d_volume",
        "(N, 2C, D, H/k, W/k)",
        "seed gradient of volume",
    ),
    TensorDoc::output("volume", "(N, 2C, D, H/k, W/k)", "V_st"),
    TensorDoc::gradient("d_feat_left", "(N, C, H, W)", "dL/dF_L"),
    TensorDoc::gradient("d_feat_right", "(N, C, H, W)", "dL/dF_R"),
];

impl Op for PlaneSweepOp {
    fn info(&self) -> OpInfo {
        OpInfo {
            name: "plane-sweep",
            id: "plane_sweep",
            equation: "Eq. 1",
            title: "plane-sweep volume in stereo space",
            spec_page: "spec/plane_sweep.md",
            module: "liga_ref::plane_sweep",
            tensors: PLANE_SWEEP_TENSORS,
        }
    }
    fn default_params(&self, profile: Profile) -> serde_json::Value {
        serde_json::to_value(PlaneSweepParams::for_profile(profile)).expect("params serialize")
    }
    fn default_tolerance(&self) -> (Tolerance, Tolerance) {
        (TOLERANCE, TOLERANCE)
    }
    fn run(
        &self,
        params: &serde_json::Value,
        inputs: &TensorMap,
        source: &str,
    ) -> Result<TensorMap> {
        self.run_views(params, &views_of(inputs), source)
    }
    fn run_views(
        &self,
        params: &serde_json::Value,
        inputs: &TensorViews,
        source: &str,
    ) -> Result<TensorMap> {
        let p: PlaneSweepParams = parse_params(params, source)?;
        let x = Inputs::of(self, inputs, source)?.finiteness_checked_by_math();
        let left = x.get::<Ix4>("feat_left")?;
        let right = x.get::<Ix4>("feat_right")?;
        let fl = x.get::<Ix1>("focal_baseline")?;
        let d_volume = x.cotangent::<Ix5>("d_volume")?;
        let volume = forward(left.view(), right.view(), fl.view(), &p)?;
        let mut out = TensorMap::new();
        if let Some(d_volume) = d_volume {
            let grads = backward(left.view(), right.view(), fl.view(), &p, d_volume.view())?;
            out.insert("d_feat_left".into(), to_dyn(grads.d_feat_left));
            out.insert("d_feat_right".into(), to_dyn(grads.d_feat_right));
        }
        out.insert("volume".into(), to_dyn(volume));
        Ok(out)
    }
    fn example_inputs(
        &self,
        params: &serde_json::Value,
        size: ExampleSize,
        seed: u64,
        with_cotangents: bool,
    ) -> Result<TensorMap> {
        let p: PlaneSweepParams = parse_params(params, "params")?;
        p.validate()?;
        let (n, c, h, w, fl) = match size {
            ExampleSize::Toy => (
                1,
                2,
                2 * p.subsample,
                8 * p.subsample,
                8.0 * p.feature_stride,
            ),
            ExampleSize::Paper => {
                let s = p.feature_stride;
                let (hi, wi) = PAPER_IMAGE_SIZE;
                let (h, w) = (hi as f64 / s, wi as f64 / s);
                if h.fract() != 0.0 || w.fract() != 0.0 {
                    return Err(Error::param(
                        "feature_stride",
                        format!(
                            "paper-sized inputs need the stride to divide {hi} x {wi}, got {s}"
                        ),
                    ));
                }
                (1, 32, h as usize, w as usize, KITTI_FOCAL_BASELINE)
            }
        };
        let mut rng = SeededRng::new(seed);
        let mut map = TensorMap::new();
        let feat = |rng: &mut SeededRng| {
            Array4::from_shape_vec((n, c, h, w), rng.uniform_vec(n * c * h * w, -1.0, 1.0))
                .expect("shape")
        };
        map.insert("feat_left".into(), to_dyn(feat(&mut rng)));
        map.insert("feat_right".into(), to_dyn(feat(&mut rng)));
        map.insert("focal_baseline".into(), to_dyn(Array1::from_elem(n, fl)));
        if with_cotangents {
            let k = p.subsample;
            let len = n * 2 * c * p.depth_bins.count * (h / k) * (w / k);
            let shape = [n, 2 * c, p.depth_bins.count, h / k, w / k];
            let data = rng.uniform_vec(len, -1.0, 1.0);
            map.insert("d_volume".into(), crate::tensor::from_flat(&shape, data)?);
        }
        Ok(map)
    }
    fn f32_model(
        &self,
        params: &serde_json::Value,
        inputs: &TensorMap,
        _results: &TensorMap,
    ) -> Result<Option<F32Judgement>> {
        let source = "float32 model";
        let p: PlaneSweepParams = parse_params(params, source)?;
        let x = Inputs::of(self, inputs, source)?.finiteness_checked_by_math();
        let left = x.get::<Ix4>("feat_left")?;
        let right = x.get::<Ix4>("feat_right")?;
        let fl = x.get::<Ix1>("focal_baseline")?;
        let d_volume = x.cotangent::<Ix5>("d_volume")?;
        Ok(Some(f32_model::judge(
            &p,
            left.view(),
            right.view(),
            fl.view(),
            d_volume,
        )))
    }
}
