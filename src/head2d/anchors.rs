//! The 2D head's anchors — paper Sec. 3.3 and supplementary Sec. 1 ("2D Detection
//! Head"); spec page `spec/head2d.md`, section "anchors-2d".
//!
//! "Following ATSS, each position is only attached with one anchor box. The anchor box
//! sizes for each level are set to {32, 64, 128, 256, 512}" (supplementary), on the
//! five pyramid levels of strides {4, 8, 16, 32, 64}.
//!
//! ```text
//! level l: stride s_l, map size (n_y, n_x) = (⌈H / s_l⌉, ⌈W / s_l⌉)
//! anchor (l, i, j):  centre (c_x, c_y) = ((j + o) s_l, (i + o) s_l),  side a_l = σ s_l
//!                    box = [c_x − a_l/2, c_y − a_l/2, c_x + a_l/2, c_y + a_l/2]
//! flat index        = Σ_{l' < l} n_y(l') n_x(l') + i n_x(l) + j      (level-major, row-major)
//! ```
//!
//! `σ` (`anchor_scale`) is 8 in the paper (sides 32…512) and 16 upstream (mmdetection's
//! `octave_base_scale`, sides 64…1024); the centre offset `o` is 0 upstream (mmdetection's
//! `center_offset = 0`: the cell's top-left corner) and 0.5 in the paper profile (the
//! cell centre; the paper does not say). `⌈H / s⌉` is the size each stride-2 convolution
//! (3 × 3, padding 1) gives: `⌈n / 2⌉` per level, and `⌈⌈n/2⌉/2⌉ = ⌈n/4⌉`.
//!
//! Every value is a product of small integers and halves, so the anchors are exact in
//! f64 (and in f32 up to sides and centres below 2^24).

use serde::{Deserialize, Serialize};

use crate::profile::Profile;
use crate::{Error, Result};

/// An axis-aligned 2D box `[x1, y1, x2, y2]`, pixels (mmdetection's form: width `x2 − x1`,
/// no `+1`).
pub type Box2d = [f64; 4];

/// The largest number of anchors this oracle builds (a guard against absurd parameters;
/// the paper's size has 33 250).
pub const MAX_ANCHORS: usize = 50_000_000;

/// Parameters of `anchors-2d`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AnchorParams {
    /// Provenance of the values.
    pub profile: Profile,
    /// The network input `(H, W)` in pixels, after upstream's crop and padding
    /// (320 × 1248 in the paper).
    pub image_size: [usize; 2],
    /// One stride per pyramid level, pixels.
    pub strides: Vec<usize>,
    /// Anchor side / stride (`σ`): 8 in the paper, 16 upstream (`octave_base_scale`).
    pub anchor_scale: f64,
    /// Centre offset `o` in units of the stride: 0.5 (paper profile), 0 (upstream).
    pub center_offset: f64,
}

impl AnchorParams {
    /// The profile's values at the paper's input size.
    pub fn for_profile(profile: Profile) -> Self {
        let (anchor_scale, center_offset) = match profile {
            Profile::Paper => (8.0, 0.5),
            Profile::Upstream => (16.0, 0.0),
        };
        AnchorParams {
            profile,
            image_size: [320, 1248],
            strides: vec![4, 8, 16, 32, 64],
            anchor_scale,
            center_offset,
        }
    }

    /// Checks every field.
    pub fn validate(&self) -> Result<()> {
        if self.image_size[0] == 0 || self.image_size[1] == 0 {
            return Err(Error::param("image_size", "both extents must be > 0"));
        }
        if self.strides.is_empty() {
            return Err(Error::param("strides", "at least one level is needed"));
        }
        for (l, &s) in self.strides.iter().enumerate() {
            if s == 0 {
                return Err(Error::param(
                    format!("strides[{l}]"),
                    "a stride must be > 0",
                ));
            }
        }
        crate::domain::positive_at_most(
            "anchor_scale",
            self.anchor_scale,
            crate::domain::MAX_EXTENT,
        )?;
        if !(0.0..=1.0).contains(&self.center_offset) {
            return Err(Error::param("center_offset", "must lie in [0, 1]"));
        }
        let total: usize = self
            .level_sizes()
            .iter()
            .map(|&(h, w)| h.saturating_mul(w))
            .fold(0usize, |a, b| a.saturating_add(b));
        if total > MAX_ANCHORS {
            return Err(Error::param(
                "image_size",
                format!("{total} anchors exceed the limit {MAX_ANCHORS}"),
            ));
        }
        Ok(())
    }

    /// `(n_y, n_x) = (⌈H / s⌉, ⌈W / s⌉)` per level.
    pub fn level_sizes(&self) -> Vec<(usize, usize)> {
        self.strides
            .iter()
            .map(|&s| {
                (
                    self.image_size[0].div_ceil(s.max(1)),
                    self.image_size[1].div_ceil(s.max(1)),
                )
            })
            .collect()
    }
}

/// The anchors of every level, concatenated.
#[derive(Clone, Debug, PartialEq)]
pub struct Anchors2d {
    /// `(A, 4)` boxes in flat order.
    pub boxes: Vec<Box2d>,
    /// Anchors per level, `Σ = A`.
    pub num_level: Vec<usize>,
}

/// Builds the anchors of the module doc.
///
/// ```
/// use liga_ref::head2d::anchors::{generate, AnchorParams};
/// use liga_ref::profile::Profile;
/// let a = generate(&AnchorParams::for_profile(Profile::Upstream)).unwrap();
/// assert_eq!(a.num_level, vec![80 * 312, 40 * 156, 20 * 78, 10 * 39, 5 * 20]);
/// assert_eq!(a.boxes.len(), 33_250);
/// assert_eq!(a.boxes[1], [4.0 - 32.0, -32.0, 4.0 + 32.0, 32.0]);
/// ```
pub fn generate(p: &AnchorParams) -> Result<Anchors2d> {
    p.validate()?;
    let sizes = p.level_sizes();
    let mut boxes = Vec::with_capacity(sizes.iter().map(|&(h, w)| h * w).sum());
    let mut num_level = Vec::with_capacity(sizes.len());
    for (&s, &(n_y, n_x)) in p.strides.iter().zip(&sizes) {
        let s = s as f64;
        let half = p.anchor_scale * s / 2.0;
        for i in 0..n_y {
            let c_y = (i as f64 + p.center_offset) * s;
            for j in 0..n_x {
                let c_x = (j as f64 + p.center_offset) * s;
                boxes.push([c_x - half, c_y - half, c_x + half, c_y + half]);
            }
        }
        num_level.push(n_y * n_x);
    }
    Ok(Anchors2d { boxes, num_level })
}
