//! LiDAR feature imitation — paper Sec. 3.2, Eq. 4; spec page `spec/imitation.md`.
//!
//! ```text
//! L_im = Σ_{F_im ∈ 𝔽_im} (1/N_pos) ‖ M_fg M_sp ( g(F_im) − F_im^lidar / E[|F_im^lidar|] ) ‖²₂   (4)
//! ```
//!
//! For one imitated pair (stereo feature `F`, LiDAR feature `T`, adapter [`crate::adapter`]
//! `g`), with cells `(n, s)` (`s` the spatial index, row-major over `(Y, X)` or `(Z, Y, X)`):
//!
//! * `M_sp[n, s] = 1` iff some channel `c` has `T[n, c, s] != 0` ([`sparse_mask`]);
//! * `M_fg[n, s]` is given (built from boxes by [`crate::imitation_mask`]);
//! * `P = M_fg · M_sp` ([`positive_mask`]), `N_pos = Σ_{n,s} P[n, s]` over the whole batch;
//! * `r[n, c, s] = g(F)[n, c, s] − T[n, c, s] / σ_c`, with the scale `σ` per channel.
//!
//! The profiles read Eq. 4 two ways ([`ImitationParams::for_profile`]):
//!
//! * paper: `L = (1/N_pos) Σ_{P=1} Σ_c r²`, `σ_c` = the mean of `|T[·, c, ·]|` over the
//!   non-zero entries of channel `c` in the batch ([`paper_scale`]); `L = 0` if `N_pos = 0`;
//! * upstream: `L = (1/N) Σ_{P=1} (1/C) Σ_c ½ r² / max(N_pos, 10)`, `σ` the running scale
//!   (an input; its update is [`update_running_scale`]).
//!
//! No gradient flows into `T`, `M_fg` or `σ` (the LiDAR model is a fixed teacher). A set
//! of pairs (the final config imitates the 3D volume and the BEV feature, each with its
//! own adapter, normaliser and scale) is the sum of the pairs' losses
//! ([`forward_set`], [`backward_set`]).

use ndarray::{Array1, Array2, ArrayD, ArrayView1, ArrayView2, ArrayViewD, CowArray, IxDyn};
use serde::{Deserialize, Serialize};

use crate::adapter::{self, AdapterLayout};
use crate::gradcheck::unravel;
use crate::profile::Profile;
use crate::tensor::{ensure_finite, ensure_shape};
use crate::{Error, Result};

/// The upstream normaliser's lower clamp: `max(N_pos, 10)` (`CLAMP_VALUE: 10.0` in
/// `configs/stereo/kitti_models/liga.3d-and-bev.yaml`, applied in
/// `anchor_head_template.py::get_imitation_reg_layer_loss`, xy-guo/LIGA-Stereo@aee3731).
pub const UPSTREAM_MIN_NORMALISER: f64 = 10.0;

/// The upstream running scale's momentum (`NormalizeLayer(momentum=0.99)`,
/// `anchor_head_template.py`, xy-guo/LIGA-Stereo@aee3731).
pub const UPSTREAM_MOMENTUM: f64 = 0.99;

/// The upstream running scale is updated only when **more than** this many positive
/// cells are present (`if bsize <= 10: return` in `NormalizeLayer.update`).
pub const UPSTREAM_MIN_UPDATE_CELLS: usize = 10;

/// The upstream running scale's initial value (`torch.ones(1, channel)`).
pub const UPSTREAM_INITIAL_SCALE: f64 = 1.0;

/// The paper scale of a channel whose LiDAR values are all zero (the expectation over
/// an empty set is undefined). An oracle choice: any positive value gives the same
/// target `0 / σ = 0`, and 1 leaves it visibly "unscaled".
pub const EMPTY_CHANNEL_SCALE: f64 = 1.0;

/// How the residuals of one positive cell are reduced.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Norm {
    /// The paper's squared L2 norm: `Σ_c r²`.
    SumOfSquares,
    /// Upstream `WeightedL2WithSigmaLoss` then `.mean(-1)`: `(1/C) Σ_c ½ r²`.
    HalfMeanOverChannels,
}

/// What the reduced cells are divided by.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum Normaliser {
    /// The paper: `N_pos`, the positive cells of the whole batch. With `N_pos = 0` the
    /// loss is defined as 0 (and so are its gradients).
    PositiveCount,
    /// Upstream: each cell's terms are multiplied by `1 / max(N_pos, min_count)`, and the
    /// sum is divided by the batch size `N`.
    ClampedCountOverBatch {
        /// The clamp, [`UPSTREAM_MIN_NORMALISER`] upstream.
        min_count: f64,
    },
}

/// Where the channel scale `σ` comes from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ScaleRule {
    /// The paper: the channel-wise mean of the non-zero `|T|` over the batch
    /// ([`paper_scale`]), computed from the LiDAR feature itself.
    NonZeroMeanAbs,
    /// Upstream: the running scale, given as an input `(C)` of positive numbers.
    Given,
}

/// Parameters of Eq. 4 for one imitated pair.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ImitationParams {
    /// The profile these values were taken from (provenance only).
    pub profile: Profile,
    /// Whether the adapter ends with a ReLU (upstream `use_relu`, false in the final config).
    pub relu: bool,
    /// The per-cell reduction.
    pub norm: Norm,
    /// The normaliser.
    pub normaliser: Normaliser,
    /// The scale.
    pub scale: ScaleRule,
}

impl ImitationParams {
    /// Each profile's reading. Neither uses the ReLU (the paper applies it only when the
    /// LiDAR feature has one; the final upstream config has `use_relu: False` on both
    /// pairs, and its LiDAR backbone is `VoxelBackBone4xNoFinalBnReLU`).
    pub fn for_profile(profile: Profile) -> Self {
        match profile {
            Profile::Paper => ImitationParams {
                profile,
                relu: false,
                norm: Norm::SumOfSquares,
                normaliser: Normaliser::PositiveCount,
                scale: ScaleRule::NonZeroMeanAbs,
            },
            Profile::Upstream => ImitationParams {
                profile,
                relu: false,
                norm: Norm::HalfMeanOverChannels,
                normaliser: Normaliser::ClampedCountOverBatch {
                    min_count: UPSTREAM_MIN_NORMALISER,
                },
                scale: ScaleRule::Given,
            },
        }
    }

    /// Checks every field.
    pub fn validate(&self) -> Result<()> {
        if let Normaliser::ClampedCountOverBatch { min_count } = self.normaliser {
            if !(min_count.is_finite() && min_count > 0.0) {
                return Err(Error::param(
                    "normaliser.clamped_count_over_batch.min_count",
                    format!("must be finite and > 0, got {min_count}"),
                ));
            }
        }
        Ok(())
    }
}

/// The inputs of one imitated pair, borrowed.
#[derive(Clone, Debug)]
pub struct PairInputs<'a> {
    /// `F`, the stereo feature, `(N, C_in, Y, X)` or `(N, C_in, Z, Y, X)`.
    pub stereo: ArrayViewD<'a, f64>,
    /// `W`, the adapter weight, `(C_out, C_in)`.
    pub weight: ArrayView2<'a, f64>,
    /// `b`, the adapter bias, `(C_out)`.
    pub bias: ArrayView1<'a, f64>,
    /// `T = F^lidar`, `(N, C_out, …)` with the spatial extents of `stereo`.
    pub lidar: ArrayViewD<'a, f64>,
    /// `M_fg`, `(N, …)` spatial extents of `stereo`, every value 0 or 1.
    pub fg_mask: ArrayViewD<'a, f64>,
    /// The running scale `σ` `(C_out)`, > 0: required with [`ScaleRule::Given`], refused
    /// with [`ScaleRule::NonZeroMeanAbs`].
    pub scale: Option<ArrayView1<'a, f64>>,
}

/// The forward results of one pair.
#[derive(Clone, Debug, PartialEq)]
pub struct ImitationOutput {
    /// The pair's loss term.
    pub loss: f64,
    /// `P = M_fg · M_sp`, `(N, …)`, 0 or 1.
    pub positive_mask: ArrayD<f64>,
    /// `N_pos = Σ P`.
    pub n_pos: usize,
    /// The scale `σ` used, `(C_out)`.
    pub scale: Array1<f64>,
}

/// Gradients of one pair's loss (the LiDAR side gets none).
#[derive(Clone, Debug, PartialEq)]
pub struct ImitationGrads {
    /// `∂L/∂F`, the layout of `stereo`; exactly 0 at every non-positive cell.
    pub d_stereo: ArrayD<f64>,
    /// `∂L/∂W`, `(C_out, C_in)`.
    pub d_weight: Array2<f64>,
    /// `∂L/∂b`, `(C_out)`.
    pub d_bias: Array1<f64>,
}

/// `M_sp`: 1 where some channel of `lidar` `(N, C, …)` is non-zero, else 0; `(N, …)`.
///
/// ```
/// use liga_ref::imitation::sparse_mask;
/// use ndarray::{ArrayD, IxDyn};
/// // N = 1, C = 2, a 1 x 3 map: cell 0 empty, cell 1 non-zero in channel 1 only.
/// let t = ArrayD::from_shape_vec(IxDyn(&[1, 2, 1, 3]), vec![0.0, 0.0, 5.0, 0.0, -1.0, 0.0]).unwrap();
/// assert_eq!(sparse_mask(t.view()).as_slice().unwrap(), &[0.0, 1.0, 1.0]);
/// ```
pub fn sparse_mask(lidar: ArrayViewD<f64>) -> ArrayD<f64> {
    let shape = lidar.shape();
    let (n_batch, channels) = (shape[0], shape[1]);
    let cells: usize = shape[2..].iter().product();
    let t = lidar.as_standard_layout();
    let t = t.as_slice().expect("standard layout");
    let mut mask = vec![0.0; n_batch * cells];
    for n in 0..n_batch {
        for c in 0..channels {
            let row = (n * channels + c) * cells;
            for s in 0..cells {
                if t[row + s] != 0.0 {
                    mask[n * cells + s] = 1.0;
                }
            }
        }
    }
    let mut mshape = vec![n_batch];
    mshape.extend_from_slice(&shape[2..]);
    ArrayD::from_shape_vec(IxDyn(&mshape), mask).expect("shape matches length")
}

/// `P = M_fg · M_sp` and `N_pos`. `fg_mask` `(N, …)` must hold only 0 and 1.
pub fn positive_mask(
    lidar: ArrayViewD<f64>,
    fg_mask: ArrayViewD<f64>,
) -> Result<(ArrayD<f64>, usize)> {
    check_fg_mask(&lidar, &fg_mask)?;
    let mut p = sparse_mask(lidar);
    let mut n_pos = 0;
    let fg = fg_mask.as_standard_layout();
    let fg = fg.as_slice().expect("standard layout");
    let ps = p.as_slice_mut().expect("standard layout");
    for (p, &fg) in ps.iter_mut().zip(fg) {
        *p *= fg;
        if *p == 1.0 {
            n_pos += 1;
        }
    }
    Ok((p, n_pos))
}

fn check_fg_mask(lidar: &ArrayViewD<f64>, fg_mask: &ArrayViewD<f64>) -> Result<()> {
    let mut expected = vec![lidar.shape()[0]];
    expected.extend_from_slice(&lidar.shape()[2..]);
    ensure_shape(
        "fg_mask",
        fg_mask,
        &expected,
        "(N, …) spatial extents of the feature",
    )?;
    let fg = fg_mask.as_standard_layout();
    for (flat, &v) in fg.as_slice().expect("standard layout").iter().enumerate() {
        if !(v == 0.0 || v == 1.0) {
            return Err(Error::param(
                format!("fg_mask{:?}", unravel(flat, fg_mask.shape())),
                format!("a mask value must be exactly 0 or 1, got {v}"),
            ));
        }
    }
    Ok(())
}

/// The paper's scale: `σ_c = (Σ |T[n, c, s]| over T != 0) / #{T[n, c, s] != 0}`, the sum
/// over `n` then `s` ascending from +0; [`EMPTY_CHANNEL_SCALE`] for an all-zero channel.
/// `lidar` is `(N, C, …)`, finite.
///
/// ```
/// use liga_ref::imitation::paper_scale;
/// use ndarray::{ArrayD, IxDyn};
/// let t = ArrayD::from_shape_vec(IxDyn(&[1, 2, 1, 3]), vec![0.0, -2.0, 4.0, 0.0, 0.0, 0.0]).unwrap();
/// assert_eq!(paper_scale(t.view()).unwrap().to_vec(), vec![3.0, 1.0]);
/// ```
pub fn paper_scale(lidar: ArrayViewD<f64>) -> Result<Array1<f64>> {
    ensure_finite("lidar", &lidar)?;
    let shape = lidar.shape();
    if shape.len() < 3 {
        return Err(Error::shape("lidar", "(N, C, …)", shape));
    }
    let (n_batch, channels) = (shape[0], shape[1]);
    let cells: usize = shape[2..].iter().product();
    let t = lidar.as_standard_layout();
    let t = t.as_slice().expect("standard layout");
    let mut scale = Array1::from_elem(channels, EMPTY_CHANNEL_SCALE);
    for c in 0..channels {
        let (mut sum, mut count) = (0.0, 0usize);
        for n in 0..n_batch {
            let row = (n * channels + c) * cells;
            for &v in &t[row..row + cells] {
                if v != 0.0 {
                    sum += v.abs();
                    count += 1;
                }
            }
        }
        if count > 0 {
            scale[c] = sum / count as f64;
        }
    }
    Ok(scale)
}

/// Everything forward and backward share: checked layout, flat data, scale, positives.
struct Prepared<'a> {
    lay: AdapterLayout,
    f: CowArray<'a, f64, IxDyn>,
    w: Vec<f64>,
    b: Vec<f64>,
    t: CowArray<'a, f64, IxDyn>,
    scale: Array1<f64>,
    positive: ArrayD<f64>,
    n_pos: usize,
}

impl Prepared<'_> {
    fn f(&self) -> &[f64] {
        self.f.as_slice().expect("standard layout")
    }
    fn t(&self) -> &[f64] {
        self.t.as_slice().expect("standard layout")
    }
}

/// A view as a row-major array, borrowed if it already is one.
trait StandardLayout<'a> {
    fn into_owned_or_standard(self) -> CowArray<'a, f64, IxDyn>;
}

impl<'a> StandardLayout<'a> for ArrayViewD<'a, f64> {
    fn into_owned_or_standard(self) -> CowArray<'a, f64, IxDyn> {
        if self.is_standard_layout() {
            CowArray::from(self)
        } else {
            CowArray::from(self.as_standard_layout().into_owned())
        }
    }
}

fn prepare<'a>(x: &PairInputs<'a>, params: &ImitationParams) -> Result<Prepared<'a>> {
    params.validate()?;
    let lay = adapter::check("stereo", &x.stereo, &x.weight, &x.bias)?;
    ensure_shape(
        "lidar",
        &x.lidar,
        &lay.output_shape(),
        "(N, C_out, …) of stereo",
    )?;
    ensure_finite("lidar", &x.lidar)?;
    let scale = match (params.scale, x.scale) {
        (ScaleRule::NonZeroMeanAbs, None) => paper_scale(x.lidar.view())?,
        (ScaleRule::NonZeroMeanAbs, Some(_)) => return Err(Error::param(
            "scale",
            "the scale rule `non_zero_mean_abs` computes σ from the LiDAR feature; do not pass one",
        )),
        (ScaleRule::Given, None) => {
            return Err(Error::param(
                "scale",
                "the scale rule `given` needs the running scale σ (C_out)",
            ))
        }
        (ScaleRule::Given, Some(s)) => {
            ensure_shape("scale", &s, &[lay.c_out], "(C_out)")?;
            for (c, &v) in s.iter().enumerate() {
                if !(v.is_finite() && v > 0.0) {
                    return Err(Error::value(
                        format!("scale[{c}]"),
                        format!("must be finite and > 0, got {v}"),
                    ));
                }
            }
            s.to_owned()
        }
    };
    let (positive, n_pos) = positive_mask(x.lidar.view(), x.fg_mask.view())?;
    // Borrowed when already row-major (the usual case), copied otherwise.
    Ok(Prepared {
        f: x.stereo.clone().into_owned_or_standard(),
        w: x.weight.iter().copied().collect(),
        b: x.bias.to_vec(),
        t: x.lidar.clone().into_owned_or_standard(),
        lay,
        scale,
        positive,
        n_pos,
    })
}

/// The residuals `r[c] = g(F)[n, c, s] − T[n, c, s] / σ_c` and pre-activations `z[c]`
/// at one cell.
fn residuals(p: &Prepared, relu: bool, n: usize, s: usize, r: &mut [f64], z: &mut [f64]) {
    let lay = &p.lay;
    for o in 0..lay.c_out {
        z[o] = adapter::pre_activation(p.f(), &p.w, &p.b, lay, n, o, s);
        let target = p.t()[(n * lay.c_out + o) * lay.cells + s] / p.scale[o];
        r[o] = adapter::activate(z[o], relu) - target;
    }
}

/// Eq. 4 for one pair, forward.
///
/// Summation order, fixed: cells `(n, s)` with `n` then `s` ascending, each cell's channels
/// ascending. Paper: `acc += Σ_c r²` per cell, `L = acc / N_pos`. Upstream, with
/// `w = 1 / max(N_pos, min_count)`: a cell adds `(Σ_c (½ · r²) · w) / C`, and
/// `L = acc / N` — the order of `WeightedL2WithSigmaLoss` (½ diff², times the weight),
/// `.mean(-1)`, `.sum() / batch_size`.
///
/// ```
/// use liga_ref::imitation::{forward, ImitationParams, PairInputs};
/// use liga_ref::profile::Profile;
/// use ndarray::{arr1, arr2, ArrayD, IxDyn};
///
/// // One channel, a 1 x 2 BEV map; only cell 1 is foreground and non-empty.
/// let stereo = ArrayD::from_shape_vec(IxDyn(&[1, 1, 1, 2]), vec![0.0, 3.0]).unwrap();
/// let lidar = ArrayD::from_shape_vec(IxDyn(&[1, 1, 1, 2]), vec![7.0, 2.0]).unwrap();
/// let fg = ArrayD::from_shape_vec(IxDyn(&[1, 1, 2]), vec![0.0, 1.0]).unwrap();
/// let (w, b) = (arr2(&[[1.0]]), arr1(&[0.0]));
/// let x = PairInputs {
///     stereo: stereo.view(), weight: w.view(), bias: b.view(),
///     lidar: lidar.view(), fg_mask: fg.view(), scale: None,
/// };
/// let out = forward(&x, &ImitationParams::for_profile(Profile::Paper)).unwrap();
/// // σ = (7 + 2) / 2 = 4.5; r = 3 − 2 / 4.5; L = r² / 1.
/// assert_eq!(out.n_pos, 1);
/// assert_eq!(out.loss, (3.0 - 2.0 / 4.5) * (3.0 - 2.0 / 4.5));
/// ```
pub fn forward(x: &PairInputs, params: &ImitationParams) -> Result<ImitationOutput> {
    let p = prepare(x, params)?;
    let lay = &p.lay;
    let mut r = vec![0.0; lay.c_out];
    let mut z = vec![0.0; lay.c_out];
    let positive = p.positive.as_slice().expect("standard layout");
    let mut acc = 0.0;
    let w_cell = match params.normaliser {
        Normaliser::PositiveCount => 1.0,
        Normaliser::ClampedCountOverBatch { min_count } => 1.0 / (p.n_pos as f64).max(min_count),
    };
    for n in 0..lay.batch {
        for s in 0..lay.cells {
            if positive[n * lay.cells + s] != 1.0 {
                continue;
            }
            residuals(&p, params.relu, n, s, &mut r, &mut z);
            match params.norm {
                Norm::SumOfSquares => {
                    let mut cell = 0.0;
                    for &ro in &r {
                        cell += ro * ro;
                    }
                    acc += cell * w_cell;
                }
                Norm::HalfMeanOverChannels => {
                    let mut cell = 0.0;
                    for &ro in &r {
                        cell += (0.5 * (ro * ro)) * w_cell;
                    }
                    acc += cell / lay.c_out as f64;
                }
            }
        }
    }
    let loss = match params.normaliser {
        Normaliser::PositiveCount if p.n_pos == 0 => 0.0,
        Normaliser::PositiveCount => acc / p.n_pos as f64,
        Normaliser::ClampedCountOverBatch { .. } => acc / lay.batch as f64,
    };
    Ok(ImitationOutput {
        loss,
        n_pos: p.n_pos,
        positive_mask: p.positive,
        scale: p.scale,
    })
}

/// Eq. 4 for one pair, backward: the gradients of `d_loss · L` with respect to the
/// stereo feature and the adapter. Same arguments as [`forward`], then `d_loss`
/// (finite). Returns fresh gradients.
///
/// At a positive cell, `∂L/∂g[c] = k · r[c]` with `k = a · q`: `a = 2` (sum of squares)
/// or `1/C` (half mean over channels), `q = 1/N_pos` (paper; 0 when `N_pos = 0`) or
/// `q = (1 / max(N_pos, min_count)) / N` (upstream); evaluated as `(d_loss · k) · r[c]`; then through the ReLU (0 where `z <= 0`) and the adapter
/// ([`crate::adapter::backward`]'s order, positive cells only). At every other cell the
/// gradient is exactly +0 and adds nothing to the adapter's gradients.
pub fn backward(x: &PairInputs, params: &ImitationParams, d_loss: f64) -> Result<ImitationGrads> {
    if !d_loss.is_finite() {
        return Err(Error::NonFinite {
            tensor: "d_loss".into(),
            index: vec![],
            value: d_loss,
        });
    }
    let p = prepare(x, params)?;
    let lay = &p.lay;
    // ∂(cell term)/∂r[c] = a · r[c]: a = 2 (Σ_c r²) or 1/C ((1/C) Σ_c ½ r²).
    let a = match params.norm {
        Norm::SumOfSquares => 2.0,
        Norm::HalfMeanOverChannels => 1.0 / lay.c_out as f64,
    };
    // The normaliser's factor: 1/N_pos (0 if N_pos = 0), or w/N.
    let q = match params.normaliser {
        Normaliser::PositiveCount if p.n_pos == 0 => 0.0,
        Normaliser::PositiveCount => 1.0 / p.n_pos as f64,
        Normaliser::ClampedCountOverBatch { min_count } => {
            (1.0 / (p.n_pos as f64).max(min_count)) / lay.batch as f64
        }
    };
    let k = a * q;
    let factor = d_loss * k;
    let mut d_f = vec![0.0; p.f().len()];
    let mut d_w = vec![0.0; p.w.len()];
    let mut d_b = vec![0.0; lay.c_out];
    let mut r = vec![0.0; lay.c_out];
    let mut z = vec![0.0; lay.c_out];
    let mut dz = vec![0.0; lay.c_out];
    let positive = p.positive.as_slice().expect("standard layout");
    for n in 0..lay.batch {
        for s in 0..lay.cells {
            if positive[n * lay.cells + s] != 1.0 {
                continue;
            }
            residuals(&p, params.relu, n, s, &mut r, &mut z);
            for o in 0..lay.c_out {
                dz[o] = if adapter::activation_passes(z[o], params.relu) {
                    factor * r[o]
                } else {
                    0.0
                };
            }
            adapter::backward_cell(p.f(), &p.w, lay, n, s, &dz, &mut d_f, &mut d_w, &mut d_b);
        }
    }
    Ok(ImitationGrads {
        d_stereo: ArrayD::from_shape_vec(IxDyn(x.stereo.shape()), d_f)
            .expect("shape matches length"),
        d_weight: Array2::from_shape_vec((lay.c_out, lay.c_in), d_w).expect("shape matches length"),
        d_bias: Array1::from_vec(d_b),
    })
}

/// `L_im` for a set of pairs, each with its own parameters: the sum of the pairs' losses
/// in the order given (from +0). Returns the sum and each pair's output.
pub fn forward_set(pairs: &[(PairInputs, ImitationParams)]) -> Result<(f64, Vec<ImitationOutput>)> {
    let mut total = 0.0;
    let mut outs = Vec::with_capacity(pairs.len());
    for (x, p) in pairs {
        let out = forward(x, p)?;
        total += out.loss;
        outs.push(out);
    }
    Ok((total, outs))
}

/// The gradients of `d_loss · L_im` for a set of pairs: each pair's [`backward`] (the
/// pairs share no parameters).
pub fn backward_set(
    pairs: &[(PairInputs, ImitationParams)],
    d_loss: f64,
) -> Result<Vec<ImitationGrads>> {
    pairs.iter().map(|(x, p)| backward(x, p, d_loss)).collect()
}

/// Parameters of the upstream running-scale update.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScaleUpdateParams {
    /// `m`: `σ ← m · σ + (1 − m) · σ_batch` ([`UPSTREAM_MOMENTUM`]).
    pub momentum: f64,
    /// The update happens only with more than this many positive cells
    /// ([`UPSTREAM_MIN_UPDATE_CELLS`]).
    pub min_cells: usize,
}

impl Default for ScaleUpdateParams {
    /// The upstream values.
    fn default() -> Self {
        ScaleUpdateParams {
            momentum: UPSTREAM_MOMENTUM,
            min_cells: UPSTREAM_MIN_UPDATE_CELLS,
        }
    }
}

impl ScaleUpdateParams {
    /// Checks every field.
    pub fn validate(&self) -> Result<()> {
        if !(self.momentum.is_finite() && (0.0..=1.0).contains(&self.momentum)) {
            return Err(Error::param(
                "momentum",
                format!("must be in [0, 1], got {:?}", self.momentum),
            ));
        }
        Ok(())
    }
}

/// The result of one running-scale step.
#[derive(Clone, Debug, PartialEq)]
pub struct ScaleUpdate {
    /// The new running scale `(C)`.
    pub scale: Array1<f64>,
    /// The batch's own mean `|T|` over the positive cells `(C)` (zeros if not updated).
    pub batch_scale: Array1<f64>,
    /// The number of positive cells.
    pub positive_cells: usize,
    /// Whether the scale changed (`positive_cells > min_cells`).
    pub updated: bool,
}

/// The upstream running-scale step (`NormalizeLayer.update` for `cw_scale`): with
/// `P` positive cells (`M_fg · M_sp`), if `P > min_cells`,
/// `σ_batch[c] = Σ_{P=1} |T[n, c, s]| / P` (zeros included: a cell is positive when *any*
/// channel is non-zero) and `σ ← (σ · m) + (σ_batch · (1 − m))`, `1 − m` in f64; otherwise
/// `σ` is returned unchanged. Upstream runs it after the loss of the same step has used
/// the old `σ`. Not differentiable (a buffer update under `torch.no_grad`).
///
/// ```
/// use liga_ref::imitation::{update_running_scale, ScaleUpdateParams};
/// use ndarray::{arr1, ArrayD, IxDyn};
/// let t = ArrayD::from_elem(IxDyn(&[1, 1, 3, 4]), 2.0); // 12 non-empty cells
/// let fg = ArrayD::from_elem(IxDyn(&[1, 3, 4]), 1.0);
/// let s = arr1(&[1.0]);
/// let u = update_running_scale(s.view(), t.view(), fg.view(), &ScaleUpdateParams::default()).unwrap();
/// assert!(u.updated);
/// assert_eq!(u.scale[0], 1.0 * 0.99 + 2.0 * (1.0 - 0.99));
/// ```
pub fn update_running_scale(
    scale: ArrayView1<f64>,
    lidar: ArrayViewD<f64>,
    fg_mask: ArrayViewD<f64>,
    params: &ScaleUpdateParams,
) -> Result<ScaleUpdate> {
    params.validate()?;
    let shape = lidar.shape();
    if !(shape.len() == 4 || shape.len() == 5) || shape.contains(&0) {
        return Err(Error::shape(
            "lidar",
            "(N, C, Y, X) or (N, C, Z, Y, X) with every extent >= 1",
            shape,
        ));
    }
    ensure_finite("lidar", &lidar)?;
    let (n_batch, channels) = (shape[0], shape[1]);
    ensure_shape("scale", &scale, &[channels], "(C)")?;
    ensure_finite("scale", &scale)?;
    let (positive, n_pos) = positive_mask(lidar.view(), fg_mask)?;
    let cells: usize = shape[2..].iter().product();
    let t = lidar.as_standard_layout();
    let t = t.as_slice().expect("standard layout");
    let positive = positive.as_slice().expect("standard layout");
    let mut batch_scale = Array1::zeros(channels);
    if n_pos <= params.min_cells {
        return Ok(ScaleUpdate {
            scale: scale.to_owned(),
            batch_scale,
            positive_cells: n_pos,
            updated: false,
        });
    }
    for c in 0..channels {
        let mut sum = 0.0;
        for n in 0..n_batch {
            let row = (n * channels + c) * cells;
            for s in 0..cells {
                if positive[n * cells + s] == 1.0 {
                    sum += t[row + s].abs();
                }
            }
        }
        batch_scale[c] = sum / n_pos as f64;
    }
    let m = params.momentum;
    let new = Array1::from_iter(
        scale
            .iter()
            .zip(batch_scale.iter())
            .map(|(&s, &b)| s * m + b * (1.0 - m)),
    );
    Ok(ScaleUpdate {
        scale: new,
        batch_scale,
        positive_cells: n_pos,
        updated: true,
    })
}
