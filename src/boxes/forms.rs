//! 3D boxes: the one canonical form, the conversions to and from the KITTI label form and
//! the paper's camera-frame form, validation, BEV corners and the BEV point-in-box test.
//! Spec: `spec/conventions.md`, section "Boxes".
//!
//! The canonical form is OpenPCDet's LiDAR-frame box ([`Box3d`]):
//!
//! ```text
//! [x, y, z, dx, dy, dz, heading]      LiDAR frame: x forward, y left, z up
//! (x, y, z)  the box centre (z centred, not the bottom)
//! dx, dy, dz the extents along the box's own x (length l), y (width w), z (height h)
//! heading    the counter-clockwise rotation about +z from the LiDAR x axis to the box x axis
//! ```
//!
//! All of the crate's box math (Eq. S1 encoding in [`crate::box_coder`], the rotated IoU in
//! [`crate::iou3d`], the foreground masks of Eq. 4) works on this form; the other forms
//! exist only at the edges. The frames are related by
//! `(x, y, z)_lidar = (z, −x, −y)_cam` (upstream `liga/utils/calibration_kitti.py`,
//! `rect_to_lidar_pseudo`, xy-guo/LIGA-Stereo@aee3731), and a KITTI label's bottom-centre
//! becomes the centre by `z_lidar = −y_cam + h/2`, with `heading = −(ry + π/2)` (upstream
//! `liga/utils/box_utils.py`, `boxes3d_kitti_camera_to_lidar`).
//!
//! Round trips: the conversions are the exact formulas above evaluated in f64, so a round
//! trip reproduces the input up to the rounding of the additions involved (at most one
//! rounding of `ry + π/2` and one of `−y + h/2` each way; see the tests).

use serde::{Deserialize, Serialize};

use crate::{Error, Result};

/// `π/2`, the offset between the KITTI yaw `ry` and the LiDAR heading
/// (`heading = −(ry + π/2)`, upstream `boxes3d_kitti_camera_to_lidar`, which uses
/// `np.pi / 2`, the same f64).
pub const HEADING_OFFSET: f64 = core::f64::consts::FRAC_PI_2;

/// Names of the seven canonical fields, in storage order (used in error messages and
/// in the spec's tensor layouts `(N, 7)`).
pub const BOX_FIELDS: [&str; 7] = ["x", "y", "z", "dx", "dy", "dz", "heading"];

/// A 3D box in the canonical LiDAR-frame form `[x, y, z, dx, dy, dz, heading]`,
/// `(x, y, z)` the centre. See the module doc.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Box3d {
    /// Centre, LiDAR x (forward), metres.
    pub x: f64,
    /// Centre, LiDAR y (left), metres.
    pub y: f64,
    /// Centre, LiDAR z (up), metres (the middle of the box, not its bottom).
    pub z: f64,
    /// Extent along the box's own x axis (the length `l`), metres, > 0.
    pub dx: f64,
    /// Extent along the box's own y axis (the width `w`), metres, > 0.
    pub dy: f64,
    /// Extent along z (the height `h`), metres, > 0.
    pub dz: f64,
    /// Rotation about +z, radians, counter-clockwise seen from above; not wrapped.
    pub heading: f64,
}

/// A KITTI label's box: `h, w, l`, the bottom-centre `(x, y, z)` in the rectified
/// camera frame (x right, y down, z forward) and the yaw `ry` about the camera y axis,
/// in the order of the label file's columns 9-15.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct KittiLabel {
    /// Height, metres.
    pub h: f64,
    /// Width, metres.
    pub w: f64,
    /// Length, metres.
    pub l: f64,
    /// Bottom-centre, camera x (right), metres.
    pub x: f64,
    /// Bottom-centre, camera y (down), metres: the box's lowest face.
    pub y: f64,
    /// Bottom-centre, camera z (forward), metres.
    pub z: f64,
    /// Yaw about the camera y axis, radians.
    pub ry: f64,
}

/// The paper's camera-frame box `{x, y, z, w, l, h, θ}` (supplementary Sec. 1, Eq. S1 and
/// the text before it): the rectified camera frame, `(x, y, z)` the bottom-centre as in a
/// KITTI label (the paper gives anchor "y coordinates" 1.78 m / 0.6 m, which are the
/// upstream anchor *bottom* heights −1.78 / −0.6 in LiDAR z), `θ` the yaw about the camera
/// y axis (the KITTI `ry`). It is the KITTI label with its fields reordered.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraBox {
    /// Bottom-centre, camera x (right), metres.
    pub x: f64,
    /// Bottom-centre, camera y (down), metres.
    pub y: f64,
    /// Bottom-centre, camera z (forward), metres.
    pub z: f64,
    /// Width, metres.
    pub w: f64,
    /// Length, metres.
    pub l: f64,
    /// Height, metres.
    pub h: f64,
    /// Yaw about the camera y axis (KITTI `ry`), radians.
    pub theta: f64,
}

impl Box3d {
    /// Builds a box from `[x, y, z, dx, dy, dz, heading]` (no validation).
    pub fn from_array(a: [f64; 7]) -> Self {
        Box3d {
            x: a[0],
            y: a[1],
            z: a[2],
            dx: a[3],
            dy: a[4],
            dz: a[5],
            heading: a[6],
        }
    }

    /// `[x, y, z, dx, dy, dz, heading]`.
    pub fn to_array(&self) -> [f64; 7] {
        [
            self.x,
            self.y,
            self.z,
            self.dx,
            self.dy,
            self.dz,
            self.heading,
        ]
    }

    /// Checks that every field is finite and every size strictly positive. `name` is how
    /// the caller refers to the box (e.g. `boxes_a[3]`); the error names `name.field`.
    ///
    /// ```
    /// use liga_ref::boxes::Box3d;
    /// let b = Box3d::from_array([1.0, 2.0, 0.0, 4.0, 0.0, 1.5, 0.0]);
    /// let err = b.validate("gt[0]").unwrap_err().to_string();
    /// assert!(err.contains("gt[0].dy"));
    /// ```
    pub fn validate(&self, name: &str) -> Result<()> {
        let a = self.to_array();
        for (i, (&v, field)) in a.iter().zip(BOX_FIELDS).enumerate() {
            if !v.is_finite() {
                return Err(Error::param(
                    format!("{name}.{field}"),
                    format!("box field must be finite, got {v}"),
                ));
            }
            if (3..6).contains(&i) && v <= 0.0 {
                return Err(Error::param(
                    format!("{name}.{field}"),
                    format!("box size must be > 0, got {v}"),
                ));
            }
        }
        Ok(())
    }

    /// From a KITTI label (camera frame, bottom-centre):
    /// `x = z_c, y = −x_c, z = −y_c + h/2, dx = l, dy = w, dz = h, heading = −(ry + π/2)`.
    pub fn from_kitti(k: &KittiLabel) -> Self {
        Box3d {
            x: k.z,
            y: -k.x,
            z: -k.y + k.h / 2.0,
            dx: k.l,
            dy: k.w,
            dz: k.h,
            heading: -(k.ry + HEADING_OFFSET),
        }
    }

    /// To a KITTI label, the inverse of [`Box3d::from_kitti`]:
    /// `x_c = −y, y_c = −(z − dz/2), z_c = x, ry = −heading − π/2`.
    pub fn to_kitti(&self) -> KittiLabel {
        KittiLabel {
            h: self.dz,
            w: self.dy,
            l: self.dx,
            x: -self.y,
            y: -(self.z - self.dz / 2.0),
            z: self.x,
            ry: -self.heading - HEADING_OFFSET,
        }
    }

    /// From the paper's camera-frame form (via the KITTI label, whose fields it reorders).
    pub fn from_camera(c: &CameraBox) -> Self {
        Box3d::from_kitti(&c.to_kitti())
    }

    /// To the paper's camera-frame form, the inverse of [`Box3d::from_camera`].
    pub fn to_camera(&self) -> CameraBox {
        CameraBox::from_kitti(&self.to_kitti())
    }

    /// The lowest z of the box, `z − dz/2`.
    pub fn z_bottom(&self) -> f64 {
        self.z - self.dz / 2.0
    }

    /// The highest z of the box, `z + dz/2`.
    pub fn z_top(&self) -> f64 {
        self.z + self.dz / 2.0
    }

    /// The BEV corners, counter-clockwise (seen from +z), starting at the box-local corner
    /// `(−dx/2, −dy/2)`, then `(+dx/2, −dy/2)`, `(+dx/2, +dy/2)`, `(−dx/2, +dy/2)`; a local
    /// point `(u, v)` maps to `(x + u cos h − v sin h, y + u sin h + v cos h)` with
    /// `cos h`, `sin h` from `libm`.
    pub fn bev_corners(&self) -> [[f64; 2]; 4] {
        let (s, c) = (libm::sin(self.heading), libm::cos(self.heading));
        let (hx, hy) = (self.dx / 2.0, self.dy / 2.0);
        let local = [[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy]];
        local.map(|[u, v]| [self.x + (u * c - v * s), self.y + (u * s + v * c)])
    }

    /// The box-local BEV coordinates `(u, v)` of a LiDAR-frame point `(px, py)`:
    /// `u = Δx cos h + Δy sin h`, `v = −Δx sin h + Δy cos h` with `Δ = p − centre`.
    pub fn bev_local(&self, px: f64, py: f64) -> (f64, f64) {
        let (s, c) = (libm::sin(self.heading), libm::cos(self.heading));
        let (ddx, ddy) = (px - self.x, py - self.y);
        (ddx * c + ddy * s, -(ddx * s) + ddy * c)
    }

    /// Whether the LiDAR-frame point `(px, py)` lies inside the box in bird's-eye view
    /// (heights ignored). Boundary rule: **closed** — a point with `|u| <= dx/2` and
    /// `|v| <= dy/2` (local coordinates of [`Box3d::bev_local`]) is inside, so points on
    /// an edge or a corner count. (Upstream's `points_in_boxes` instead uses a strict test
    /// with a 1e-2 m margin in float32, `liga/ops/roiaware_pool3d/src/roiaware_pool3d.cpp`,
    /// `check_pt_in_box3d_cpu`; an op that wants that rule can apply it to `bev_local`.)
    ///
    /// ```
    /// use liga_ref::boxes::Box3d;
    /// let b = Box3d::from_array([0.0, 0.0, 0.0, 4.0, 2.0, 1.5, 0.0]);
    /// assert!(b.contains_bev_point(2.0, 1.0)); // a corner: closed rule
    /// assert!(!b.contains_bev_point(2.0 + 1e-12, 0.0));
    /// ```
    pub fn contains_bev_point(&self, px: f64, py: f64) -> bool {
        let (u, v) = self.bev_local(px, py);
        u.abs() <= self.dx / 2.0 && v.abs() <= self.dy / 2.0
    }
}

impl KittiLabel {
    /// The label columns in file order `[h, w, l, x, y, z, ry]`.
    pub fn to_array(&self) -> [f64; 7] {
        [self.h, self.w, self.l, self.x, self.y, self.z, self.ry]
    }

    /// From `[h, w, l, x, y, z, ry]`.
    pub fn from_array(a: [f64; 7]) -> Self {
        KittiLabel {
            h: a[0],
            w: a[1],
            l: a[2],
            x: a[3],
            y: a[4],
            z: a[5],
            ry: a[6],
        }
    }
}

impl CameraBox {
    /// `[x, y, z, w, l, h, θ]`.
    pub fn to_array(&self) -> [f64; 7] {
        [self.x, self.y, self.z, self.w, self.l, self.h, self.theta]
    }

    /// From `[x, y, z, w, l, h, θ]`.
    pub fn from_array(a: [f64; 7]) -> Self {
        CameraBox {
            x: a[0],
            y: a[1],
            z: a[2],
            w: a[3],
            l: a[4],
            h: a[5],
            theta: a[6],
        }
    }

    /// The same box as a KITTI label (a reordering; bit-exact both ways).
    pub fn to_kitti(&self) -> KittiLabel {
        KittiLabel {
            h: self.h,
            w: self.w,
            l: self.l,
            x: self.x,
            y: self.y,
            z: self.z,
            ry: self.theta,
        }
    }

    /// From a KITTI label (a reordering; bit-exact both ways).
    pub fn from_kitti(k: &KittiLabel) -> Self {
        CameraBox {
            x: k.x,
            y: k.y,
            z: k.z,
            w: k.w,
            l: k.l,
            h: k.h,
            theta: k.ry,
        }
    }
}

/// Reads an `(N, 7)` tensor of canonical boxes, validating each; box `i` is named
/// `name[i]` in errors.
pub fn boxes_from_rows(name: &str, rows: ndarray::ArrayView2<f64>) -> Result<Vec<Box3d>> {
    if rows.ncols() != 7 {
        return Err(Error::shape(
            name,
            "(N, 7) boxes [x, y, z, dx, dy, dz, heading]",
            rows.shape(),
        ));
    }
    let mut out = Vec::with_capacity(rows.nrows());
    for (i, r) in rows.outer_iter().enumerate() {
        let b = Box3d::from_array([r[0], r[1], r[2], r[3], r[4], r[5], r[6]]);
        b.validate(&format!("{name}[{i}]"))?;
        out.push(b);
    }
    Ok(out)
}

/// Writes boxes as an `(N, 7)` tensor.
pub fn boxes_to_rows(boxes: &[Box3d]) -> ndarray::Array2<f64> {
    let mut a = ndarray::Array2::zeros((boxes.len(), 7));
    for (i, b) in boxes.iter().enumerate() {
        for (j, v) in b.to_array().into_iter().enumerate() {
            a[[i, j]] = v;
        }
    }
    a
}
