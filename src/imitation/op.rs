//! Registry adapters for Eq. 4, LiDAR feature imitation: the adapter `g`
//! ([`crate::adapter`]), the foreground mask ([`crate::imitation_mask`]), the loss over
//! the final config's pair set and the running-scale step ([`crate::imitation`]).
//!
//! The loss op imitates up to two pairs, named after the final upstream config: `bev`
//! (the BEV feature after the BEV hourglass, `(N, C, Y, X)`) and `volume` (the 3D volume,
//! `(N, C, Z, Y, X)`). A pair takes part when its `stereo_<pair>` tensor is given.

use std::f64::consts::PI;

use ndarray::{Array1, Array2, Array3, ArrayD, ArrayView1, Ix1, Ix2, Ix3, IxDyn};
use serde::{Deserialize, Serialize};

use crate::float32::{Arithmetic, F32Judgement, SAFETY, UNIT_ROUNDOFF};
use crate::gradcheck::Tolerance;
use crate::imitation::f32_model;
use crate::imitation::{self, ImitationParams, PairInputs, ScaleRule, ScaleUpdateParams};
use crate::imitation_mask::{foreground_mask, ForegroundMaskParams, UPSTREAM_RANGE};
use crate::profile::Profile;
use crate::registry::{parse_params, ExampleSize, Inputs, Op, OpInfo, TensorDoc};
use crate::rng::SeededRng;
use crate::tensor::{from_flat, TensorMap, TensorSource};
use crate::{adapter, Error, Result};

/// Tolerance for f64 candidates of the adapter and the loss: sums of `C_in` products per
/// element and sums over all positive cells; another summation order moves the result by
/// a few ulp per term.
pub const TOLERANCE: Tolerance = Tolerance::new(1e-12, 1e-10);

/// Masks are 0/1: compared exactly.
pub const MASK_TOLERANCE: Tolerance = Tolerance::new(0.0, 0.0);

/// The pair names of the loss op, in the order their losses are summed.
pub const PAIRS: [&str; 2] = ["bev", "volume"];

/// Parameters of the loss op: one [`ImitationParams`] per pair. A pair may be left
/// out (JSON: no `bev` or no `volume` entry) when the inputs do not give it either.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ImitationSetParams {
    /// The `bev` pair (upstream `spatial_features_2d`, 64 channels, `conv2d` adapter).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub bev: Option<ImitationParams>,
    /// The `volume` pair (upstream `volume_features`, 32 channels, `conv3d` adapter).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub volume: Option<ImitationParams>,
}

impl ImitationSetParams {
    /// Both pairs with the profile's parameters (the final config treats them alike).
    pub fn for_profile(profile: Profile) -> Self {
        ImitationSetParams {
            bev: Some(ImitationParams::for_profile(profile)),
            volume: Some(ImitationParams::for_profile(profile)),
        }
    }

    /// The parameters of `pair` (`bev` or `volume`), if given.
    pub fn of(&self, pair: &str) -> Option<&ImitationParams> {
        if pair == "bev" {
            self.bev.as_ref()
        } else {
            self.volume.as_ref()
        }
    }
}

/// Parameters of the adapter op.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AdapterParams {
    /// The profile these values were taken from (provenance only).
    pub profile: Profile,
    /// Whether a ReLU follows the convolution.
    pub relu: bool,
}

fn scalar(v: f64) -> ArrayD<f64> {
    ArrayD::from_elem(IxDyn(&[]), v)
}

// ---------------------------------------------------------------------------------------
// The adapter g.

/// The adapter `g` in the registry.
pub struct ImitationAdapterOp;

/// The tensors of [`ImitationAdapterOp`].
const IMITATION_ADAPTER_TENSORS: &[TensorDoc] = &[
    TensorDoc::input(
        "feature",
        "(N, C_in, Y, X) or (N, C_in, Z, Y, X)",
        "stereo feature F",
    ),
    TensorDoc::input("weight", "(C_out, C_in)", "1x1 convolution weight W"),
    TensorDoc::input("bias", "(C_out)", "bias b"),
    TensorDoc::cotangent("d_adapted", "(N, C_out, ...)", "seed gradient of adapted"),
    TensorDoc::output("adapted", "(N, C_out, ...)", "g(F)"),
    TensorDoc::gradient("d_feature", "layout of feature", "dL/dF"),
    TensorDoc::gradient("d_weight", "(C_out, C_in)", "dL/dW"),
    TensorDoc::gradient("d_bias", "(C_out)", "dL/db"),
];

impl Op for ImitationAdapterOp {
    fn info(&self) -> OpInfo {
        OpInfo {
            name: "imitation-adapter",
            id: "imitation_adapter",
            equation: "Eq. 4 (g)",
            title: "imitation adapter: 1x1 convolution with optional ReLU",
            spec_page: "spec/imitation.md",
            module: "liga_ref::adapter",
            tensors: IMITATION_ADAPTER_TENSORS,
        }
    }
    fn default_params(&self, profile: Profile) -> serde_json::Value {
        serde_json::to_value(AdapterParams {
            profile,
            relu: false,
        })
        .expect("params serialize")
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
        let p: AdapterParams = parse_params(params, source)?;
        let x = Inputs::of(self, inputs, source)?;
        let f = x.get::<IxDyn>("feature")?;
        let w = x.get::<Ix2>("weight")?;
        let b = x.get::<Ix1>("bias")?;
        let d = x.cotangent::<IxDyn>("d_adapted")?;
        let mut out = TensorMap::new();
        out.insert("adapted".into(), adapter::forward(f.view(), w, b, p.relu)?);
        if let Some(d) = d {
            let g = adapter::backward(f, w, b, p.relu, d)?;
            out.insert("d_feature".into(), g.d_feature);
            out.insert("d_weight".into(), g.d_weight.into_dyn());
            out.insert("d_bias".into(), g.d_bias.into_dyn());
        }
        Ok(out)
    }
    fn example_inputs(
        &self,
        params: &serde_json::Value,
        size: ExampleSize,
        seed: u64,
        with_cotangents: bool,
    ) -> Result<TensorMap> {
        let p: AdapterParams = parse_params(params, "params")?;
        // Paper size: the profile's own BEV grid (300 × 288 paper, 304 × 288 upstream;
        // spec/conventions.md, "One BEV grid per profile").
        let [n_y, n_x] = crate::anchors::bev_grid(p.profile);
        let shape: Vec<usize> = match size {
            ExampleSize::Toy => vec![1, 3, 2, 3, 4],
            ExampleSize::Paper => vec![1, 32, 5, n_y, n_x],
        };
        let mut rng = SeededRng::new(seed);
        let c = shape[1];
        let len: usize = shape.iter().product();
        let mut map = TensorMap::new();
        map.insert(
            "feature".into(),
            from_flat(&shape, rng.uniform_vec(len, -1.0, 1.0))?,
        );
        map.insert(
            "weight".into(),
            from_flat(&[c, c], rng.uniform_vec(c * c, -0.3, 0.3))?,
        );
        map.insert(
            "bias".into(),
            from_flat(&[c], rng.uniform_vec(c, -0.1, 0.1))?,
        );
        if with_cotangents {
            map.insert(
                "d_adapted".into(),
                from_flat(&shape, rng.uniform_vec(len, -1.0, 1.0))?,
            );
        }
        Ok(map)
    }
    /// The float32 model (`spec/imitation.md`, "Float32 error model"): with `|·|` the
    /// same 1×1 convolution on absolute values, `z` errs by `(C_in + 3) u (|W||F| + |b|)`;
    /// the ReLU is 1-Lipschitz. The gradients are sums of `C_out` (for `d_feature`) and
    /// `N · cells` (for `d_weight`, `d_bias`) products: `(m + 2) u` times the same sums
    /// of absolute values. A ReLU decision with `|z| <= SAFETY · err(z)` is unstable:
    /// that cell's `d_feature` elements are exempt, and the jump it can cause in
    /// `d_weight`, `d_bias` (`|g| |F|`, `|g|`) is added to their allowance.
    fn f32_model(
        &self,
        params: &serde_json::Value,
        inputs: &TensorMap,
        results: &TensorMap,
    ) -> Result<Option<F32Judgement>> {
        let source = "float32 model";
        let p: AdapterParams = parse_params(params, source)?;
        let x = Inputs::of(self, inputs, source)?;
        let f = x.get::<IxDyn>("feature")?;
        let w = x.get::<Ix2>("weight")?;
        let b = x.get::<Ix1>("bias")?;
        let (fa, wa, ba) = (f.mapv(f64::abs), w.mapv(f64::abs), b.mapv(f64::abs));
        let u = UNIT_ROUNDOFF;
        let (c_out, c_in) = w.dim();
        let abs_z = adapter::forward(fa.view(), wa.view(), ba.view(), false)?;
        let err_z = abs_z.mapv(|a| (c_in as f64 + 3.0) * u * a);
        let mut j = F32Judgement::new();
        j.bound("adapted", err_z.clone());
        let Some(g) = x.cotangent::<IxDyn>("d_adapted")? else {
            return Ok(Some(j));
        };
        let z = adapter::forward(f.view(), w, b, false)?;
        let unstable = ndarray::Zip::from(&z)
            .and(&err_z)
            .map_collect(|&z, &e| p.relu && z.abs() <= SAFETY * e);
        // |dz|: the cotangent where the ReLU passes it (or may pass it).
        let dz_abs = ndarray::Zip::from(&g)
            .and(&z)
            .and(&unstable)
            .map_collect(|&g, &z, &un| {
                if !p.relu || z > 0.0 || un {
                    g.abs()
                } else {
                    0.0
                }
            });
        let jump = ndarray::Zip::from(g)
            .and(&unstable)
            .map_collect(|&g, &un| if un { g.abs() } else { 0.0 });
        let sums = adapter::backward(fa.view(), wa.view(), ba.view(), false, dz_abs.view())?;
        let jumps = adapter::backward(fa.view(), wa.view(), ba.view(), false, jump.view())?;
        let cells = z.len() / c_out.max(1);
        let d_feature = sums.d_feature.mapv(|a| (c_out as f64 + 2.0) * u * a);
        let d_weight = sums
            .d_weight
            .into_dyn()
            .mapv(|a| (cells as f64 + 2.0) * u * a);
        let d_bias = sums
            .d_bias
            .into_dyn()
            .mapv(|a| (cells as f64 + 1.0) * u * a);
        j.bound("d_feature", d_feature);
        j.bound_plus("d_weight", d_weight, &jumps.d_weight.into_dyn());
        j.bound_plus("d_bias", d_bias, &jumps.d_bias.into_dyn());
        // A flipped ReLU at cell (n, o, s) changes d_feature[n, i, s] for every i.
        let shape = f.shape().to_vec();
        let (n_batch, spatial) = (shape[0], f.len() / (shape[0] * c_in).max(1));
        for (flat, &un) in unstable.iter().enumerate() {
            if un {
                let n = flat / (c_out * spatial);
                let s = flat % spatial;
                for i in 0..c_in {
                    j.unstable("d_feature", (n * c_in + i) * spatial + s);
                }
            }
        }
        let _ = (n_batch, results);
        Ok(Some(j))
    }
}

// ---------------------------------------------------------------------------------------
// The foreground mask.

/// `M_fg` in the registry.
pub struct ImitationMaskOp;

/// The tensors of [`ImitationMaskOp`].
const IMITATION_MASK_TENSORS: &[TensorDoc] = &[
    TensorDoc::fixed_input(
        "boxes",
        "(N, M, 7)",
        "LiDAR-frame [x, y, z, dx, dy, dz, heading] per sample; all-zero rows are padding",
    ),
    TensorDoc::output("fg_mask", "(N, Y, X) or (N, Z, Y, X)", "M_fg, 0 or 1").mask(),
];

impl Op for ImitationMaskOp {
    fn info(&self) -> OpInfo {
        OpInfo {
            name: "imitation-mask",
            id: "imitation_mask",
            equation: "Eq. 4 (M_fg)",
            title: "foreground mask of the imitation loss from ground-truth boxes",
            spec_page: "spec/imitation.md",
            module: "liga_ref::imitation_mask",
            tensors: IMITATION_MASK_TENSORS,
        }
    }
    fn default_params(&self, profile: Profile) -> serde_json::Value {
        serde_json::to_value(ForegroundMaskParams::for_profile(profile)).expect("params serialize")
    }
    fn default_tolerance(&self) -> (Tolerance, Tolerance) {
        (MASK_TOLERANCE, MASK_TOLERANCE)
    }
    fn run(
        &self,
        params: &serde_json::Value,
        inputs: &TensorMap,
        source: &str,
    ) -> Result<TensorMap> {
        let p: ForegroundMaskParams = parse_params(params, source)?;
        let boxes = Inputs::of(self, inputs, source)?.get::<Ix3>("boxes")?;
        let mut out = TensorMap::new();
        out.insert("fg_mask".into(), foreground_mask(boxes, &p)?);
        Ok(out)
    }
    fn example_inputs(
        &self,
        params: &serde_json::Value,
        size: ExampleSize,
        seed: u64,
        _with_cotangents: bool,
    ) -> Result<TensorMap> {
        let p: ForegroundMaskParams = parse_params(params, "params")?;
        p.validate()?;
        let count = match size {
            ExampleSize::Toy => 3,
            ExampleSize::Paper => 40,
        };
        let mut map = TensorMap::new();
        map.insert(
            "boxes".into(),
            random_cars(&mut SeededRng::new(seed), 1, count, &p.range).into_dyn(),
        );
        Ok(map)
    }
    /// The float32 model (`spec/imitation.md`, "Float32 error model";
    /// [`f32_model::judge_mask`]): the mask is exact, and a cell whose point-in-box tests
    /// are within float32 error of a box's edge (and inside no box beyond it) is unstable.
    fn f32_model(
        &self,
        params: &serde_json::Value,
        inputs: &TensorMap,
        _results: &TensorMap,
    ) -> Result<Option<F32Judgement>> {
        let source = "float32 model";
        let p: ForegroundMaskParams = parse_params(params, source)?;
        let boxes = Inputs::of(self, inputs, source)?.get::<Ix3>("boxes")?;
        Ok(Some(f32_model::judge_mask(boxes, &p)?))
    }
    fn has_f64_model(&self) -> bool {
        true
    }
    /// `f64_unstable` (`spec/imitation.md`, "What is exact";
    /// [`f32_model::judge_mask_in`] with [`Arithmetic::F64`]): the mask is decided exactly
    /// for the given f64 inputs, and a cell whose point-in-box margin is within the error
    /// of a straightforward f64 evaluation (and inside no box beyond it) is exempt, since
    /// another correct f64 implementation rounds its own way.
    fn f64_model(
        &self,
        params: &serde_json::Value,
        inputs: &TensorMap,
        _results: &TensorMap,
    ) -> Result<Option<F32Judgement>> {
        let source = "f64 model";
        let p: ForegroundMaskParams = parse_params(params, source)?;
        let boxes = Inputs::of(self, inputs, source)?.get::<Ix3>("boxes")?;
        Ok(Some(f32_model::judge_mask_in(Arithmetic::F64, boxes, &p)?))
    }
}

/// `count` car-sized boxes per sample with centres inside `range` (LiDAR frame) and
/// headings in `[−π, π)`: `(n, count, 7)`.
pub fn random_cars(rng: &mut SeededRng, n: usize, count: usize, range: &[f64; 6]) -> Array3<f64> {
    let mut boxes = Array3::zeros((n, count, 7));
    for i in 0..n {
        for m in 0..count {
            let row = [
                rng.uniform(range[0] + 2.0, range[3] - 2.0),
                rng.uniform(range[1] + 2.0, range[4] - 2.0),
                rng.uniform(range[2] + 1.0, range[5] - 1.0),
                rng.uniform(3.2, 4.6),
                rng.uniform(1.4, 1.9),
                rng.uniform(1.3, 1.8),
                rng.uniform(-PI, PI),
            ];
            for (j, v) in row.into_iter().enumerate() {
                boxes[[i, m, j]] = v;
            }
        }
    }
    boxes
}

// ---------------------------------------------------------------------------------------
// The loss over the pair set.

/// The tensors of `pair` (`bev` or `volume`), read through the table. Each pair's axes
/// are its own (`C_in`, `C_out`, `Y`, `X` of the BEV pair are not the volume's).
fn pair_inputs<'a, S: TensorSource>(inputs: &Inputs<'a, S>, pair: &str) -> Result<PairInputs<'a>> {
    let n = |what: &str| pair_name(pair, what);
    let x = inputs.fresh_axes();
    Ok(PairInputs {
        stereo: x.get::<IxDyn>(&n("stereo"))?,
        weight: x.get::<Ix2>(&n("weight"))?,
        bias: x.get::<Ix1>(&n("bias"))?,
        lidar: x.get::<IxDyn>(&n("lidar"))?,
        fg_mask: x.get::<IxDyn>(&n("fg_mask"))?,
        scale: x.optional::<Ix1>(&n("scale"))?,
    })
}

/// Eq. 4 over the pair set in the registry.
pub struct ImitationLossOp;

fn pair_name(pair: &str, what: &str) -> String {
    format!("{what}_{pair}")
}

/// The tensors of [`ImitationLossOp`]: per pair (`bev`, then `volume`, the order of
/// [`PAIRS`]) its inputs, outputs and gradients, then the shared cotangent and total.
const IMITATION_LOSS_TENSORS: &[TensorDoc] = &[
    TensorDoc::input(
        "stereo_bev",
        "(N, C_in, Y, X)",
        "stereo feature F (the pair takes part iff given)",
    ),
    TensorDoc::input("weight_bev", "(C_out, C_in)", "adapter weight W"),
    TensorDoc::input("bias_bev", "(C_out)", "adapter bias b"),
    TensorDoc::fixed_input(
        "lidar_bev",
        "(N, C_out, Y, X)",
        "LiDAR feature F^lidar (teacher)",
    ),
    TensorDoc::fixed_input(
        "fg_mask_bev",
        "(N, Y, X)",
        "M_fg, 0 or 1 (see imitation-mask)",
    )
    .mask(),
    TensorDoc::fixed_input(
        "scale_bev",
        "(C_out)",
        "running scale (scale rule `given` only)",
    ),
    TensorDoc::output("loss_bev", "()", "the pair's loss term"),
    TensorDoc::output("n_pos_bev", "()", "N_pos = sum of positive_mask").integer(),
    TensorDoc::output("positive_mask_bev", "(N, Y, X)", "M_fg * M_sp").mask(),
    TensorDoc::output("scale_used_bev", "(C_out)", "the scale sigma used"),
    TensorDoc::gradient("d_stereo_bev", "(N, C_in, Y, X)", "dL/dF"),
    TensorDoc::gradient("d_weight_bev", "(C_out, C_in)", "dL/dW"),
    TensorDoc::gradient("d_bias_bev", "(C_out)", "dL/db"),
    TensorDoc::input(
        "stereo_volume",
        "(N, C_in, Z, Y, X)",
        "stereo feature F (the pair takes part iff given)",
    ),
    TensorDoc::input("weight_volume", "(C_out, C_in)", "adapter weight W"),
    TensorDoc::input("bias_volume", "(C_out)", "adapter bias b"),
    TensorDoc::fixed_input(
        "lidar_volume",
        "(N, C_out, Z, Y, X)",
        "LiDAR feature F^lidar (teacher)",
    ),
    TensorDoc::fixed_input(
        "fg_mask_volume",
        "(N, Z, Y, X)",
        "M_fg, 0 or 1 (see imitation-mask)",
    )
    .mask(),
    TensorDoc::fixed_input(
        "scale_volume",
        "(C_out)",
        "running scale (scale rule `given` only)",
    ),
    TensorDoc::output("loss_volume", "()", "the pair's loss term"),
    TensorDoc::output("n_pos_volume", "()", "N_pos = sum of positive_mask").integer(),
    TensorDoc::output("positive_mask_volume", "(N, Z, Y, X)", "M_fg * M_sp").mask(),
    TensorDoc::output("scale_used_volume", "(C_out)", "the scale sigma used"),
    TensorDoc::gradient("d_stereo_volume", "(N, C_in, Z, Y, X)", "dL/dF"),
    TensorDoc::gradient("d_weight_volume", "(C_out, C_in)", "dL/dW"),
    TensorDoc::gradient("d_bias_volume", "(C_out)", "dL/db"),
    TensorDoc::cotangent("d_loss", "()", "seed gradient of loss"),
    TensorDoc::output(
        "loss",
        "()",
        "L_im, the sum of the pairs' terms (bev first)",
    ),
];

impl Op for ImitationLossOp {
    fn info(&self) -> OpInfo {
        OpInfo {
            name: "imitation",
            id: "imitation",
            equation: "Eq. 4",
            title: "LiDAR feature imitation loss over the imitated pairs (bev, volume)",
            spec_page: "spec/imitation.md",
            module: "liga_ref::imitation",
            tensors: IMITATION_LOSS_TENSORS,
        }
    }
    fn default_params(&self, profile: Profile) -> serde_json::Value {
        serde_json::to_value(ImitationSetParams::for_profile(profile)).expect("params serialize")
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
        let p: ImitationSetParams = parse_params(params, source)?;
        let inputs = Inputs::of(self, inputs, source)?;
        let d_loss = inputs.optional_scalar("d_loss")?;
        let mut out = TensorMap::new();
        let mut total = 0.0;
        let mut any = false;
        for pair in PAIRS {
            let n = |what: &str| pair_name(pair, what);
            if !inputs.has(&n("stereo")) {
                for what in ["weight", "bias", "lidar", "fg_mask", "scale"] {
                    if inputs.has(&n(what)) {
                        return Err(Error::format(
                            source,
                            format!("`{}` given without `{}`", n(what), n("stereo")),
                        ));
                    }
                }
                continue;
            }
            let pp = p.of(pair).ok_or_else(|| {
                Error::param(
                    "parameters",
                    format!(
                        "the inputs give `{}` but the parameters have no `{pair}` entry \
                         (see `liga-ref params imitation`)",
                        n("stereo")
                    ),
                )
            })?;
            any = true;
            let x = pair_inputs(&inputs, pair)?;
            let res = imitation::forward(&x, pp)?;
            total += res.loss;
            out.insert(n("loss"), scalar(res.loss));
            out.insert(n("n_pos"), scalar(res.n_pos as f64));
            out.insert(n("positive_mask"), res.positive_mask);
            out.insert(n("scale_used"), res.scale.into_dyn());
            if let Some(d) = d_loss {
                let g = imitation::backward(&x, pp, d)?;
                out.insert(n("d_stereo"), g.d_stereo);
                out.insert(n("d_weight"), g.d_weight.into_dyn());
                out.insert(n("d_bias"), g.d_bias.into_dyn());
            }
        }
        if !any {
            return Err(Error::format(
                source,
                "no imitated pair: give `stereo_bev` and/or `stereo_volume` with their tensors",
            ));
        }
        out.insert("loss".into(), scalar(total));
        Ok(out)
    }
    /// The float32 model (`spec/imitation.md`, "Float32 error model";
    /// [`f32_model::judge_pair`] per pair): the scale, the adapter's `z`, the residuals,
    /// the sums over channels and positive cells, the gradients through the adapter;
    /// the total adds the pairs' bounds and one rounding. A LiDAR value float32 rounds
    /// to 0 (flipping `M_sp` or the paper scale) and the ReLU at its kink are unstable.
    fn f32_model(
        &self,
        params: &serde_json::Value,
        inputs: &TensorMap,
        results: &TensorMap,
    ) -> Result<Option<F32Judgement>> {
        let source = "float32 model";
        let p: ImitationSetParams = parse_params(params, source)?;
        let inputs = Inputs::of(self, inputs, source)?;
        let d_loss = inputs.optional_scalar("d_loss")?;
        let mut j = F32Judgement::new();
        let (mut bound, mut total, mut unstable) = (0.0, 0.0, false);
        for pair in PAIRS {
            let n = |what: &str| pair_name(pair, what);
            if !inputs.has(&n("stereo")) {
                continue;
            }
            let pp = p.of(pair).ok_or_else(|| {
                Error::param(
                    "parameters",
                    format!("no `{pair}` entry for `{}`", n("stereo")),
                )
            })?;
            let x = pair_inputs(&inputs, pair)?;
            let v = f32_model::judge_pair(&x, pp, pair, d_loss, results, &mut j)?;
            bound += v.bound;
            total += v.loss;
            unstable |= v.unstable;
        }
        j.bound_uniform("loss", bound + UNIT_ROUNDOFF * total.abs());
        if unstable {
            j.unstable("loss", 0);
        }
        Ok(Some(j))
    }
    fn example_inputs(
        &self,
        params: &serde_json::Value,
        size: ExampleSize,
        seed: u64,
        with_cotangents: bool,
    ) -> Result<TensorMap> {
        let p: ImitationSetParams = parse_params(params, "params")?;
        // Paper size: the profile's own BEV grid and range (300 × 288 over the paper's
        // range, 304 × 288 over upstream's; spec/conventions.md, "One BEV grid per
        // profile"), taken from the `bev` pair's profile. Toy size keeps upstream's range.
        // The profile of whichever pair is given (`bev` first).
        let profile = p
            .bev
            .or(p.volume)
            .map(|pair| pair.profile)
            .ok_or_else(|| Error::param("parameters", "neither a `bev` nor a `volume` pair"))?;
        let [n_y, n_x] = crate::anchors::bev_grid(profile);
        let (c_bev, c_vol, z, y, x, boxes) = match size {
            ExampleSize::Toy => (3, 2, 2, 6, 5, 2),
            ExampleSize::Paper => (64, 32, 5, n_y, n_x, 40),
        };
        let range = match size {
            ExampleSize::Toy => UPSTREAM_RANGE,
            ExampleSize::Paper => ForegroundMaskParams::for_profile(profile).range,
        };
        let mut rng = SeededRng::new(seed);
        let mut map = TensorMap::new();
        let cars = random_cars(&mut rng, 1, boxes, &range);
        for pair in PAIRS {
            let (c, spatial) = if pair == "bev" {
                (c_bev, vec![y, x])
            } else {
                (c_vol, vec![z, y, x])
            };
            let Some(pp) = p.of(pair) else {
                continue;
            };
            let mut mask_params = ForegroundMaskParams::for_profile(pp.profile);
            mask_params.range = range;
            mask_params.grid = spatial.clone();
            let fg = foreground_mask(cars.view(), &mask_params)?;
            let n = |what: &str| pair_name(pair, what);
            let mut shape = vec![1, c];
            shape.extend_from_slice(&spatial);
            let len: usize = shape.iter().product();
            map.insert(
                n("stereo"),
                from_flat(&shape, rng.uniform_vec(len, -1.0, 1.0))?,
            );
            let w: Array2<f64> =
                Array2::from_shape_vec((c, c), rng.uniform_vec(c * c, -0.3, 0.3)).expect("shape");
            map.insert(n("weight"), w.into_dyn());
            map.insert(n("bias"), from_flat(&[c], rng.uniform_vec(c, -0.1, 0.1))?);
            // LiDAR features: about half of the cells empty (all channels 0).
            let mut lidar = rng.uniform_vec(len, -1.0, 2.0);
            let cells = len / c;
            for s in 0..cells {
                if rng.below(2) == 0 {
                    for ch in 0..c {
                        lidar[ch * cells + s] = 0.0;
                    }
                }
            }
            map.insert(n("lidar"), from_flat(&shape, lidar)?);
            map.insert(n("fg_mask"), fg);
            if pp.scale == ScaleRule::Given {
                map.insert(
                    n("scale"),
                    Array1::from_vec(rng.uniform_vec(c, 0.5, 2.0)).into_dyn(),
                );
            }
        }
        if with_cotangents {
            map.insert("d_loss".into(), scalar(1.0));
        }
        Ok(map)
    }
}

// ---------------------------------------------------------------------------------------
// The running-scale step.

/// The running scale, the LiDAR feature and the mask, read through the table.
type ScaleUpdateInputs<'a> = (
    ArrayView1<'a, f64>,
    ndarray::ArrayViewD<'a, f64>,
    ndarray::ArrayViewD<'a, f64>,
);

fn scale_update_inputs<'a>(
    op: &ImitationScaleUpdateOp,
    inputs: &'a TensorMap,
    source: &'a str,
) -> Result<ScaleUpdateInputs<'a>> {
    let x = Inputs::of(op, inputs, source)?;
    Ok((
        x.get::<Ix1>("scale")?,
        x.get::<IxDyn>("lidar")?,
        x.get::<IxDyn>("fg_mask")?,
    ))
}

/// The upstream running-scale update in the registry.
pub struct ImitationScaleUpdateOp;

/// The tensors of [`ImitationScaleUpdateOp`].
const IMITATION_SCALE_UPDATE_TENSORS: &[TensorDoc] = &[
    TensorDoc::fixed_input("scale", "(C)", "running scale before the step"),
    TensorDoc::fixed_input("lidar", "(N, C, Y, X) or (N, C, Z, Y, X)", "LiDAR feature"),
    TensorDoc::fixed_input("fg_mask", "(N, Y, X) or (N, Z, Y, X)", "M_fg, 0 or 1").mask(),
    TensorDoc::output("new_scale", "(C)", "running scale after the step"),
    TensorDoc::output(
        "batch_scale",
        "(C)",
        "mean |F^lidar| over the positive cells (0 if no update)",
    ),
    TensorDoc::output("positive_cells", "()", "number of positive cells").integer(),
    TensorDoc::output("updated", "()", "1 if positive_cells > min_cells, else 0").mask(),
];

impl Op for ImitationScaleUpdateOp {
    fn info(&self) -> OpInfo {
        OpInfo {
            name: "imitation-scale-update",
            id: "imitation_scale_update",
            equation: "Eq. 4 (upstream running scale)",
            title:
                "upstream running-scale step of the imitation target (momentum 0.99, > 10 cells)",
            spec_page: "spec/imitation.md",
            module: "liga_ref::imitation::update_running_scale",
            tensors: IMITATION_SCALE_UPDATE_TENSORS,
        }
    }
    fn default_params(&self, _profile: Profile) -> serde_json::Value {
        serde_json::to_value(ScaleUpdateParams::default()).expect("params serialize")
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
        let p: ScaleUpdateParams = parse_params(params, source)?;
        let (scale, lidar, fg) = scale_update_inputs(self, inputs, source)?;
        let u = imitation::update_running_scale(scale, lidar, fg, &p)?;
        let mut out = TensorMap::new();
        out.insert("new_scale".into(), u.scale.into_dyn());
        out.insert("batch_scale".into(), u.batch_scale.into_dyn());
        out.insert("positive_cells".into(), scalar(u.positive_cells as f64));
        out.insert("updated".into(), scalar(if u.updated { 1.0 } else { 0.0 }));
        Ok(out)
    }
    /// The float32 model (`spec/imitation.md`, "Float32 error model";
    /// [`f32_model::judge_scale_update`]): the batch mean and the momentum step; counts
    /// exact; a LiDAR value float32 rounds to 0 where it flips a cell's positivity is
    /// unstable.
    fn f32_model(
        &self,
        params: &serde_json::Value,
        inputs: &TensorMap,
        _results: &TensorMap,
    ) -> Result<Option<F32Judgement>> {
        let source = "float32 model";
        let p: ScaleUpdateParams = parse_params(params, source)?;
        let (scale, lidar, fg) = scale_update_inputs(self, inputs, source)?;
        Ok(Some(f32_model::judge_scale_update(scale, lidar, fg, &p)?))
    }
    fn example_inputs(
        &self,
        params: &serde_json::Value,
        size: ExampleSize,
        seed: u64,
        _with_cotangents: bool,
    ) -> Result<TensorMap> {
        let _: ScaleUpdateParams = parse_params(params, "params")?;
        let loss = ImitationLossOp;
        let set = serde_json::to_value(ImitationSetParams::for_profile(Profile::Upstream))
            .expect("params serialize");
        let ex = loss.example_inputs(&set, size, seed, false)?;
        let mut map = TensorMap::new();
        for (from, to) in [
            ("scale_volume", "scale"),
            ("lidar_volume", "lidar"),
            ("fg_mask_volume", "fg_mask"),
        ] {
            map.insert(to.into(), ex[from].clone());
        }
        Ok(map)
    }
}
