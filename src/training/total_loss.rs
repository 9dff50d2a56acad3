//! The total training loss — paper Sec. 3.4, Eq. 5; spec page `spec/total_loss.md`.
//!
//! ```text
//! L     = L_depth + L_det + λ_im L_im + λ_2d L_2d                                  (5)
//! L_det = L_cls + λ_reg^L1 L_reg^L1 + λ_reg^IoU L_reg^IoU + λ_dir L_dir
//! ```
//!
//! with the paper's `λ_reg^L1 = 0.5`, `λ_reg^IoU = 1.0`, `λ_dir = 0.2`, `λ_2d = 1.0`,
//! `λ_im = 1.0` (Sec. 4, "Training Details"). The op takes the **term values** (each the
//! output of another op: `depth-loss`, the 3D head's `det-loss`, `imitation`, `loss-2d`)
//! and returns `L`, its parts, each weighted term and the values upstream's training log
//! shows; the gradient is `∂L/∂term = λ_term`. Both assemblies, in evaluation order:
//!
//! ```text
//! paper:    L_det = ((λ_cls L_cls + λ_L1 L_L1) + λ_IoU L_IoU) + λ_dir L_dir
//!           L_im  = λ_im (L_im,bev + L_im,volume)          (Eq. 4 sums over its pairs)
//!           L_2d  = λ_2d ((L_2d,cls + L_2d,bbox) + L_2d,ctr)
//!           L     = ((λ_depth L_depth + L_det) + L_im) + L_2d
//! upstream: box   = (λ_L1 L_L1 + λ_IoU L_IoU) + λ_dir L_dir          (anchor_head_template.py)
//!           rpn   = ((λ_cls L_cls + box) + λ_im L_im,bev) + λ_im L_im,volume
//!           2d    = ((0 + L_2d,cls) + L_2d,bbox) + L_2d,ctr           (mmdet_2d_head.py)
//!           L     = (rpn + λ_depth L_depth) + λ_2d 2d                  (liga.py)
//! ```
//!
//! Upstream has no `λ_2d` (1) and its depth weight is `ce` weight × prediction weight
//! (1.0 × 1.0). The two assemblies give the same real number; they differ only in
//! rounding (the order of the additions). The training log's keys are in
//! [`LOG_KEYS`]; `rpn_loss_iou` is logged before its weight (upstream
//! `tb_dict['rpn_loss_iou'] = iou_loss_src.sum()`), every other head term after it.

use serde::{Deserialize, Serialize};

use crate::profile::Profile;
use crate::{Error, Result};

/// How the terms are added up.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Assembly {
    /// Eq. 5 as printed.
    Paper,
    /// The authors' code (module doc).
    Upstream,
}

/// Parameters of `total-loss`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TotalLossParams {
    /// Provenance of the values.
    pub profile: Profile,
    /// The order of the additions.
    pub assembly: Assembly,
    /// Weight of `L_depth` (1; upstream `LOSS_TYPE {'ce': 1.0}` × `WEIGHTS [1.0]`).
    pub lambda_depth: f64,
    /// Weight of `L_cls` (1; upstream `cls_weight`).
    pub lambda_cls: f64,
    /// `λ_reg^L1` (0.5; upstream `loc_weight`).
    pub lambda_reg_l1: f64,
    /// `λ_reg^IoU` (1.0; upstream `iou_weight`).
    pub lambda_reg_iou: f64,
    /// `λ_dir` (0.2; upstream `dir_weight`).
    pub lambda_dir: f64,
    /// `λ_im` (1.0; upstream `imitation_weight`, applied to each pair).
    pub lambda_im: f64,
    /// `λ_2d` (1.0; upstream has none: 1).
    pub lambda_2d: f64,
}

impl TotalLossParams {
    /// The profile's values (the same λs; the assembly differs).
    pub fn for_profile(profile: Profile) -> Self {
        TotalLossParams {
            profile,
            assembly: match profile {
                Profile::Paper => Assembly::Paper,
                Profile::Upstream => Assembly::Upstream,
            },
            lambda_depth: 1.0,
            lambda_cls: 1.0,
            lambda_reg_l1: 0.5,
            lambda_reg_iou: 1.0,
            lambda_dir: 0.2,
            lambda_im: 1.0,
            lambda_2d: 1.0,
        }
    }

    /// Checks every field.
    pub fn validate(&self) -> Result<()> {
        for (name, v) in [
            ("lambda_depth", self.lambda_depth),
            ("lambda_cls", self.lambda_cls),
            ("lambda_reg_l1", self.lambda_reg_l1),
            ("lambda_reg_iou", self.lambda_reg_iou),
            ("lambda_dir", self.lambda_dir),
            ("lambda_im", self.lambda_im),
            ("lambda_2d", self.lambda_2d),
        ] {
            crate::domain::weight(name, v)?;
        }
        Ok(())
    }
}

/// The term values, each the output of another op.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct Terms {
    /// `L_depth` (`depth-loss`'s `loss`; upstream log `loss_depth_0_ce`).
    pub l_depth: f64,
    /// `L_cls` (`det-loss`'s `l_cls`, before `λ_cls`).
    pub l_cls: f64,
    /// `L_reg^L1` (`det-loss`'s `l_reg_l1`, before `λ_reg^L1`).
    pub l_reg_l1: f64,
    /// `L_reg^IoU` (`det-loss`'s `l_reg_iou`, before `λ_reg^IoU`).
    pub l_reg_iou: f64,
    /// `L_dir` (`det-loss`'s `l_dir`, before `λ_dir`).
    pub l_dir: f64,
    /// The BEV pair of Eq. 4 (`imitation`'s `loss_bev`).
    pub l_im_bev: f64,
    /// The volume pair of Eq. 4 (`imitation`'s `loss_volume`).
    pub l_im_volume: f64,
    /// `loss-2d`'s `loss_cls`.
    pub l_2d_cls: f64,
    /// `loss-2d`'s `loss_bbox`.
    pub l_2d_bbox: f64,
    /// `loss-2d`'s `loss_centerness`.
    pub l_2d_centerness: f64,
}

/// The names of [`Terms`]' fields as the op's inputs, in field order.
pub const TERM_NAMES: [&str; 10] = [
    "L_depth",
    "L_cls",
    "L_reg_l1",
    "L_reg_iou",
    "L_dir",
    "L_im_bev",
    "L_im_volume",
    "L_2d_cls",
    "L_2d_bbox",
    "L_2d_centerness",
];

impl Terms {
    /// From values in [`TERM_NAMES`] order.
    pub fn from_array(v: [f64; 10]) -> Self {
        Terms {
            l_depth: v[0],
            l_cls: v[1],
            l_reg_l1: v[2],
            l_reg_iou: v[3],
            l_dir: v[4],
            l_im_bev: v[5],
            l_im_volume: v[6],
            l_2d_cls: v[7],
            l_2d_bbox: v[8],
            l_2d_centerness: v[9],
        }
    }

    /// In [`TERM_NAMES`] order.
    pub fn to_array(&self) -> [f64; 10] {
        [
            self.l_depth,
            self.l_cls,
            self.l_reg_l1,
            self.l_reg_iou,
            self.l_dir,
            self.l_im_bev,
            self.l_im_volume,
            self.l_2d_cls,
            self.l_2d_bbox,
            self.l_2d_centerness,
        ]
    }
}

/// Upstream's training-log keys the op reproduces, each with the output that holds it
/// (`log_<key>`).
pub const LOG_KEYS: [&str; 15] = [
    "loss",
    "loss_rpn",
    "rpn_loss",
    "loss_depth",
    "loss_depth_0_ce",
    "rpn_loss_cls",
    "rpn_loss_loc",
    "rpn_loss_iou",
    "rpn_loss_dir",
    "rpn_loss_imitation_spatial_features_2d",
    "rpn_loss_imitation_volume_features",
    "rpn2d_loss_cls",
    "rpn2d_loss_bbox",
    "rpn2d_loss_centerness",
    "loss_rpn2d",
];

/// The results: `L`, its parts, the weighted terms and the log values.
#[derive(Clone, Debug, PartialEq)]
pub struct TotalLoss {
    /// `L`.
    pub l: f64,
    /// `L_det` (weighted 3D head terms).
    pub l_det: f64,
    /// `λ_im L_im`.
    pub l_im: f64,
    /// `λ_2d L_2d`.
    pub l_2d: f64,
    /// Each term times its weight, in [`TERM_NAMES`] order (the three 2D terms times λ_2d).
    pub weighted: [f64; 10],
    /// The values of [`LOG_KEYS`], in that order.
    pub log: [f64; 15],
}

/// `∂L/∂term` in [`TERM_NAMES`] order: the weights.
pub fn gradient(p: &TotalLossParams) -> [f64; 10] {
    [
        p.lambda_depth,
        p.lambda_cls,
        p.lambda_reg_l1,
        p.lambda_reg_iou,
        p.lambda_dir,
        p.lambda_im,
        p.lambda_im,
        p.lambda_2d,
        p.lambda_2d,
        p.lambda_2d,
    ]
}

/// Eq. 5 in the chosen assembly (module doc).
pub fn forward(p: &TotalLossParams, t: &Terms) -> Result<TotalLoss> {
    p.validate()?;
    for (name, v) in TERM_NAMES.iter().zip(t.to_array()) {
        if !v.is_finite() {
            return Err(Error::param(
                *name,
                format!("term value must be finite, got {v}"),
            ));
        }
    }
    let lambda = gradient(p);
    let v = t.to_array();
    let weighted: [f64; 10] = std::array::from_fn(|i| lambda[i] * v[i]);
    let [w_depth, w_cls, w_l1, w_iou, w_dir, w_bev, w_vol, _, _, _] = weighted;
    let sum_2d_paper = (t.l_2d_cls + t.l_2d_bbox) + t.l_2d_centerness;
    let sum_2d_upstream = ((0.0 + t.l_2d_cls) + t.l_2d_bbox) + t.l_2d_centerness;
    let (l, l_det, l_im, l_2d, rpn) = match p.assembly {
        Assembly::Paper => {
            let l_det = ((w_cls + w_l1) + w_iou) + w_dir;
            let l_im = p.lambda_im * (t.l_im_bev + t.l_im_volume);
            let l_2d = p.lambda_2d * sum_2d_paper;
            let l = ((w_depth + l_det) + l_im) + l_2d;
            (l, l_det, l_im, l_2d, (l_det + w_bev) + w_vol)
        }
        Assembly::Upstream => {
            let l_det = w_cls + ((w_l1 + w_iou) + w_dir);
            let rpn = (l_det + w_bev) + w_vol;
            let l_2d = p.lambda_2d * sum_2d_upstream;
            let l = (rpn + w_depth) + l_2d;
            (l, l_det, w_bev + w_vol, l_2d, rpn)
        }
    };
    let log = [
        l,
        rpn,
        rpn,
        w_depth,
        t.l_depth,
        w_cls,
        w_l1,
        t.l_reg_iou,
        w_dir,
        w_bev,
        w_vol,
        t.l_2d_cls,
        t.l_2d_bbox,
        t.l_2d_centerness,
        sum_2d_upstream,
    ];
    Ok(TotalLoss {
        l,
        l_det,
        l_im,
        l_2d,
        weighted,
        log,
    })
}
