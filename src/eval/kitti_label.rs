//! KITTI object labels and calibration files: reading, writing, and the conversions
//! between a label and the crate's canonical box. Spec page `spec/evaluation.md`
//! ("KITTI files").
//!
//! A label line has 15 whitespace-separated fields, 16 for a detection (the score):
//!
//! ```text
//! type truncated occluded alpha  x1 y1 x2 y2  h w l  x y z  ry  [score]
//! ```
//!
//! `type` is kept as written (any class name, including `DontCare`, `Van`, `Misc`);
//! `truncated` is a real in `[0, 1]` (or `-1` in detection files), `occluded` an integer
//! (`0..=3`, or `-1`), `alpha` and `ry` radians, the 2D box `x1 y1 x2 y2` pixels,
//! `h w l` metres, `x y z` the bottom centre in the rectified camera frame. The box
//! columns are [`crate::boxes::KittiLabel`]; [`crate::boxes::Box3d::from_kitti`] and
//! [`crate::boxes::Box3d::to_kitti`] convert to and from the canonical (pseudo-LiDAR)
//! box.
//!
//! Rules (each an error naming the file and the 1-based line number):
//! * every line has exactly 15 or 16 fields; blank lines are errors (the authors'
//!   reader fails on them too); a file's lines must all have the same count;
//! * every number parses as a finite f64 (`occluded` as an integer);
//! * the sizes `h, w, l` are `> 0`, except on `DontCare` lines, whose box columns KITTI
//!   fills with `-1` / `-1000` / `-10` and which only use the 2D box;
//! * the 2D box has `x1 <= x2` and `y1 <= y2`.
//!
//! Writing uses Rust's shortest round-trip formatting of each f64, so
//! `parse(format(o)) == o` bit for bit (tested).
//!
//! The 2D box of a 3D box ([`image_box`]) is the bounding rectangle of its eight
//! projected corners, clipped to `[0, W − 1] × [0, H − 1]` when the image size is given;
//! a box with a corner nearer than [`MIN_CORNER_DEPTH`] to the image plane is an error.

use std::path::Path;

use crate::boxes::{Box3d, KittiLabel};
use crate::{Error, Result};

/// Upstream rejects boxes with a corner at rectified depth `< 0.01` m when projecting
/// (`boxes3d_kitti_camera_to_imageboxes`, `fix_neg_z_bug=True`, `liga/utils/box_utils.py`).
pub const MIN_CORNER_DEPTH: f64 = 0.01;

/// The class name KITTI uses for regions to ignore.
pub const DONT_CARE: &str = "DontCare";

/// One line of a KITTI label or detection file.
#[derive(Clone, Debug, PartialEq)]
pub struct KittiObject {
    /// The class name as written (`Car`, `Pedestrian`, `Cyclist`, `Van`, `DontCare`, ...).
    pub name: String,
    /// Truncation in `[0, 1]` (`-1` in detection files).
    pub truncated: f64,
    /// Occlusion level `0..=3` (`-1` in detection files).
    pub occluded: i64,
    /// Observation angle, radians.
    pub alpha: f64,
    /// 2D box `[x1, y1, x2, y2]`, pixels.
    pub bbox: [f64; 4],
    /// The 3D box columns `h w l x y z ry`.
    pub label: KittiLabel,
    /// The score (detections only).
    pub score: Option<f64>,
}

/// Parses one line; the error text names the field.
pub fn parse_line(line: &str) -> std::result::Result<KittiObject, String> {
    let f: Vec<&str> = line.split_whitespace().collect();
    if f.len() != 15 && f.len() != 16 {
        return Err(format!(
            "expected 15 fields (16 with a score), got {}",
            f.len()
        ));
    }
    let num = |i: usize, what: &str| -> std::result::Result<f64, String> {
        let v: f64 = f[i]
            .parse()
            .map_err(|_| format!("field {} ({what}) is not a number: `{}`", i + 1, f[i]))?;
        if !v.is_finite() {
            return Err(format!(
                "field {} ({what}) is not finite: `{}`",
                i + 1,
                f[i]
            ));
        }
        Ok(v)
    };
    let name = f[0].to_string();
    let truncated = num(1, "truncated")?;
    let occluded: i64 = f[2]
        .parse()
        .map_err(|_| format!("field 3 (occluded) is not an integer: `{}`", f[2]))?;
    let alpha = num(3, "alpha")?;
    let bbox = [num(4, "x1")?, num(5, "y1")?, num(6, "x2")?, num(7, "y2")?];
    let label = KittiLabel {
        h: num(8, "h")?,
        w: num(9, "w")?,
        l: num(10, "l")?,
        x: num(11, "x")?,
        y: num(12, "y")?,
        z: num(13, "z")?,
        ry: num(14, "ry")?,
    };
    let score = if f.len() == 16 {
        Some(num(15, "score")?)
    } else {
        None
    };
    if !(bbox[0] <= bbox[2] && bbox[1] <= bbox[3]) {
        return Err(format!(
            "2D box must have x1 <= x2 and y1 <= y2, got [{}, {}, {}, {}]",
            bbox[0], bbox[1], bbox[2], bbox[3]
        ));
    }
    if name != DONT_CARE && !(label.h > 0.0 && label.w > 0.0 && label.l > 0.0) {
        return Err(format!(
            "sizes h, w, l must be > 0, got {:?}, {:?}, {:?}",
            label.h, label.w, label.l
        ));
    }
    Ok(KittiObject {
        name,
        truncated,
        occluded,
        alpha,
        bbox,
        label,
        score,
    })
}

/// Formats one object as a label line (16 fields when it has a score), with the
/// shortest decimal that reads back to the same f64.
pub fn format_line(o: &KittiObject) -> String {
    let k = &o.label;
    let mut s = format!(
        "{} {} {} {} {} {} {} {} {} {} {} {} {} {} {}",
        o.name,
        o.truncated,
        o.occluded,
        o.alpha,
        o.bbox[0],
        o.bbox[1],
        o.bbox[2],
        o.bbox[3],
        k.h,
        k.w,
        k.l,
        k.x,
        k.y,
        k.z,
        k.ry
    );
    if let Some(score) = o.score {
        s.push_str(&format!(" {score}"));
    }
    s
}

/// Parses a whole label file's text; `path` names it in errors (with the line number).
pub fn parse_label_text(path: &Path, text: &str) -> Result<Vec<KittiObject>> {
    let mut out: Vec<KittiObject> = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let o =
            parse_line(line).map_err(|e| Error::format(path, format!("line {}: {e}", i + 1)))?;
        if let Some(first) = out.first() {
            if first.score.is_some() != o.score.is_some() {
                return Err(Error::format(
                    path,
                    format!(
                        "line {}: {} fields, but line 1 has {}",
                        i + 1,
                        if o.score.is_some() { 16 } else { 15 },
                        if first.score.is_some() { 16 } else { 15 }
                    ),
                ));
            }
        }
        out.push(o);
    }
    Ok(out)
}

/// Reads a label or detection file.
pub fn read_label_file(path: &Path) -> Result<Vec<KittiObject>> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    parse_label_text(path, &text)
}

/// Writes a label or detection file, one line per object, each ending in `\n`.
pub fn write_label_file(path: &Path, objects: &[KittiObject]) -> Result<()> {
    let mut text = String::new();
    for o in objects {
        text.push_str(&format_line(o));
        text.push('\n');
    }
    std::fs::write(path, text).map_err(|e| Error::io(path, e))
}

/// The camera matrices of a KITTI calibration file. Only `P2` (the left colour camera)
/// is used; `R0_rect` and `Tr_velo_to_cam` are read and checked when present (LIGA
/// works in the pseudo-LiDAR frame of [`crate::boxes`], which needs neither).
#[derive(Clone, Debug, PartialEq)]
pub struct Calib {
    /// `P2`, 3 × 4, row-major: rectified camera → image of camera 2.
    pub p2: [[f64; 4]; 3],
    /// `R0_rect`, 3 × 3, when present.
    pub r0_rect: Option<[[f64; 3]; 3]>,
    /// `Tr_velo_to_cam`, 3 × 4, when present.
    pub tr_velo_to_cam: Option<[[f64; 4]; 3]>,
}

/// Parses a calibration file's text (`key: v1 v2 ...` lines; blank lines allowed).
pub fn parse_calib_text(path: &Path, text: &str) -> Result<Calib> {
    let mut p2 = None;
    let mut r0 = None;
    let mut tr = None;
    for (i, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let at = |reason: String| Error::format(path, format!("line {}: {reason}", i + 1));
        let (key, rest) = line
            .split_once(':')
            .ok_or_else(|| at("expected `key: numbers`".into()))?;
        let mut vals = Vec::new();
        for tok in rest.split_whitespace() {
            let v: f64 = tok
                .parse()
                .map_err(|_| at(format!("`{}`: not a number: `{tok}`", key.trim())))?;
            if !v.is_finite() {
                return Err(at(format!("`{}`: not finite: `{tok}`", key.trim())));
            }
            vals.push(v);
        }
        let want = |n: usize| -> Result<()> {
            if vals.len() != n {
                return Err(at(format!(
                    "`{}` needs {n} numbers, got {}",
                    key.trim(),
                    vals.len()
                )));
            }
            Ok(())
        };
        match key.trim() {
            "P2" => {
                want(12)?;
                p2 = Some(rows34(&vals));
            }
            "R0_rect" | "R_rect" => {
                want(9)?;
                r0 = Some([
                    [vals[0], vals[1], vals[2]],
                    [vals[3], vals[4], vals[5]],
                    [vals[6], vals[7], vals[8]],
                ]);
            }
            "Tr_velo_to_cam" | "Tr_velo_cam" => {
                want(12)?;
                tr = Some(rows34(&vals));
            }
            _ => {}
        }
    }
    let p2 = p2.ok_or_else(|| Error::format(path, "no `P2:` line"))?;
    Ok(Calib {
        p2,
        r0_rect: r0,
        tr_velo_to_cam: tr,
    })
}

fn rows34(v: &[f64]) -> [[f64; 4]; 3] {
    [
        [v[0], v[1], v[2], v[3]],
        [v[4], v[5], v[6], v[7]],
        [v[8], v[9], v[10], v[11]],
    ]
}

/// Reads a KITTI calibration file.
pub fn read_calib_file(path: &Path) -> Result<Calib> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    parse_calib_text(path, &text)
}

impl Calib {
    /// Projects a rectified-camera point: `(u, v, depth)` with
    /// `[u·d, v·d, d] = P2 · [x, y, z, 1]` (sums left to right).
    pub fn project(&self, p: [f64; 3]) -> (f64, f64, f64) {
        let row = |r: &[f64; 4]| r[0] * p[0] + r[1] * p[1] + r[2] * p[2] + r[3];
        let d = row(&self.p2[2]);
        (row(&self.p2[0]) / d, row(&self.p2[1]) / d, d)
    }
}

/// The eight corners of a label's box in the rectified camera frame, in the order
/// `(±l/2, ±w/2)` over the bottom face (y = y_label) then the top face (y − h):
/// `X = x + cos(ry)·u + sin(ry)·v`, `Z = z − sin(ry)·u + cos(ry)·v` for the box-frame
/// offsets `u` along the length and `v` along the width.
pub fn camera_corners(k: &KittiLabel) -> [[f64; 3]; 8] {
    let (s, c) = (libm::sin(k.ry), libm::cos(k.ry));
    let (hl, hw) = (k.l / 2.0, k.w / 2.0);
    let uv = [(hl, hw), (hl, -hw), (-hl, -hw), (-hl, hw)];
    let mut out = [[0.0; 3]; 8];
    for (face, y) in [k.y, k.y - k.h].into_iter().enumerate() {
        for (i, &(u, v)) in uv.iter().enumerate() {
            out[face * 4 + i] = [k.x + c * u + s * v, y, k.z - s * u + c * v];
        }
    }
    out
}

/// The 2D box `[x1, y1, x2, y2]` of a label's 3D box: min and max of the projected
/// corners (in corner order), then clipped to `[0, W − 1] × [0, H − 1]` if
/// `image_size = Some([W, H])`. `what` names the box in errors.
pub fn image_box(
    calib: &Calib,
    k: &KittiLabel,
    image_size: Option<[f64; 2]>,
    what: &str,
) -> Result<[f64; 4]> {
    let mut b = [
        f64::INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::NEG_INFINITY,
    ];
    for (i, p) in camera_corners(k).iter().enumerate() {
        if p[2].is_nan() || p[2] < MIN_CORNER_DEPTH {
            return Err(Error::param(
                what,
                format!(
                    "corner {i} has rectified depth {} < {MIN_CORNER_DEPTH} m: no 2D box",
                    p[2]
                ),
            ));
        }
        let (u, v, _) = calib.project(*p);
        b = [b[0].min(u), b[1].min(v), b[2].max(u), b[3].max(v)];
    }
    if let Some([w, h]) = image_size {
        b = [
            b[0].clamp(0.0, w - 1.0),
            b[1].clamp(0.0, h - 1.0),
            b[2].clamp(0.0, w - 1.0),
            b[3].clamp(0.0, h - 1.0),
        ];
    }
    Ok(b)
}

/// The observation angle of a label's box, `alpha = ry − atan2(x, z)` evaluated as
/// upstream writes it, `−atan2(−y_lidar, x_lidar) + ry` with `(x, y)_lidar = (z, −x)_cam`,
/// i.e. `−atan2(x, z) + ry` (libm `atan2`).
pub fn alpha_of(k: &KittiLabel) -> f64 {
    -libm::atan2(k.x, k.z) + k.ry
}

/// A detection line for a canonical (pseudo-LiDAR) box: the KITTI columns by
/// [`Box3d::to_kitti`], `alpha` by [`alpha_of`], the 2D box by [`image_box`],
/// truncation and occlusion `-1` as upstream writes them.
pub fn detection_from_box(
    name: &str,
    b: &Box3d,
    score: f64,
    calib: &Calib,
    image_size: Option<[f64; 2]>,
    what: &str,
) -> Result<KittiObject> {
    b.validate(what)?;
    let label = b.to_kitti();
    Ok(KittiObject {
        name: name.to_string(),
        truncated: -1.0,
        occluded: -1,
        alpha: alpha_of(&label),
        bbox: image_box(calib, &label, image_size, what)?,
        label,
        score: Some(score),
    })
}
