//! `liga-ref eval`: reading a KITTI ground-truth directory and a detection directory into
//! frames, and reporting the result as the official devkit's text table or as JSON.
//! Spec page `spec/evaluation.md` ("The command").

use std::path::{Path, PathBuf};

use super::kitti_eval::{EvalResult, Frame, OverlapSet, DIFFICULTIES};
use super::kitti_label::read_label_file;
use super::overlap::Metric;
use crate::{Error, Result};

/// The JSON schema name of `liga-ref eval --json`.
pub const EVAL_SCHEMA: &str = "liga-ref-eval";

/// Its version: 2 since the frames are exactly the ground-truth (or listed) frames
/// (`unused_detection_files` replaced version 1's `frames_without_gt`).
pub const EVAL_SCHEMA_VERSION: u32 = 2;

/// Which average to report.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Average {
    /// 11 recall positions, recall 0 included.
    R11,
    /// 40 recall positions, recall 0 excluded.
    R40,
}

/// What was read.
#[derive(Clone, Debug, PartialEq)]
pub struct Loaded {
    /// Frame names: the ground-truth file stems (or the `--frames` list), in frame order
    /// ([`frame_order`]).
    pub names: Vec<String>,
    /// The frames, same order.
    pub frames: Vec<Frame>,
    /// Detection files whose stem is no frame: not evaluated (the devkit and the authors'
    /// `eval.py` evaluate exactly the ground-truth or split-list frames).
    pub unused_det: Vec<String>,
    /// Frames without a detection file: evaluated with no detections.
    pub without_det: Vec<String>,
}

impl Loaded {
    /// The warnings `liga-ref eval` prints on stderr (none when every frame has a
    /// detection file and every detection file is a frame): the count and the first
    /// names of each kind.
    pub fn warnings(&self) -> Vec<String> {
        let first = |names: &[String]| {
            let shown: Vec<&str> = names.iter().take(5).map(String::as_str).collect();
            let more = if names.len() > shown.len() {
                ", …"
            } else {
                ""
            };
            format!("{}{more}", shown.join(", "))
        };
        let mut out = Vec::new();
        if !self.unused_det.is_empty() {
            out.push(format!(
                "{} detection file(s) belong to no evaluated frame and are ignored: {}",
                self.unused_det.len(),
                first(&self.unused_det)
            ));
        }
        if !self.without_det.is_empty() {
            out.push(format!(
                "{} frame(s) have no detection file and count as frames without detections: {}",
                self.without_det.len(),
                first(&self.without_det)
            ));
        }
        out
    }
}

fn stems(dir: &Path) -> Result<Vec<String>> {
    let meta = std::fs::metadata(dir).map_err(|e| Error::io(dir, e))?;
    if !meta.is_dir() {
        return Err(Error::format(dir, "not a directory"));
    }
    let mut out = Vec::new();
    for entry in std::fs::read_dir(dir).map_err(|e| Error::io(dir, e))? {
        let entry = entry.map_err(|e| Error::io(dir, e))?;
        let p = entry.path();
        if p.is_file() && p.extension().is_some_and(|x| x == "txt") {
            if let Some(s) = p.file_stem().and_then(|s| s.to_str()) {
                out.push(s.to_string());
            }
        }
    }
    frame_order(&mut out);
    Ok(out)
}

/// Sorts frame names: by number when every name is a decimal number (`000009` before
/// `000010`, and `9` before `10`; equal numbers by name), else by name.
pub fn frame_order(names: &mut [String]) {
    let numeric = !names.is_empty()
        && names
            .iter()
            .all(|n| !n.is_empty() && n.bytes().all(|b| b.is_ascii_digit()));
    if numeric {
        // Compare as numbers without parsing (names may be longer than any integer):
        // leading zeros stripped, then the shorter is the smaller, then digit by digit.
        names.sort_by(|a, b| {
            let (ta, tb) = (a.trim_start_matches('0'), b.trim_start_matches('0'));
            ta.len()
                .cmp(&tb.len())
                .then_with(|| ta.cmp(tb))
                .then_with(|| a.cmp(b))
        });
    } else {
        names.sort();
    }
}

/// Reads an `ImageSets/val.txt`-style frame list: one frame name per line, surrounding
/// white space ignored, blank lines skipped. Errors: the file unreadable, empty, or a
/// name repeated (naming the line).
pub fn read_frame_list(path: &Path) -> Result<Vec<String>> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    let mut names: Vec<String> = Vec::new();
    let mut seen = std::collections::BTreeSet::new();
    for (i, line) in text.lines().enumerate() {
        let name = line.trim();
        if name.is_empty() {
            continue;
        }
        if !seen.insert(name.to_string()) {
            return Err(Error::format(
                path,
                format!("line {}: frame `{name}` is listed twice", i + 1),
            ));
        }
        names.push(name.to_string());
    }
    if names.is_empty() {
        return Err(Error::format(path, "the frame list names no frame"));
    }
    Ok(names)
}

/// Reads the frames to evaluate: every `gt_dir/<frame>.txt`, or, when `frames` is given,
/// exactly the listed frames (each must have a ground-truth file), in frame order
/// ([`frame_order`]); each frame's detections from `det_dir/<frame>.txt` when that file
/// exists, else none. Detection files of no frame are not read (see [`Loaded`]).
/// Errors: a directory missing or not a directory, no `.txt` file in `gt_dir`, a listed
/// frame without a ground-truth file, a ground-truth line with a score, a detection line
/// without one, and every error of [`read_label_file`] (naming the file and line).
pub fn read_dirs(gt_dir: &Path, det_dir: &Path, frames: Option<&[String]>) -> Result<Loaded> {
    let g = stems(gt_dir)?;
    let d = stems(det_dir)?;
    if g.is_empty() {
        return Err(Error::format(gt_dir, "no ground-truth label files (*.txt)"));
    }
    let gt_set: std::collections::BTreeSet<&str> = g.iter().map(String::as_str).collect();
    let det_set: std::collections::BTreeSet<&str> = d.iter().map(String::as_str).collect();
    let names: Vec<String> = match frames {
        None => g.clone(),
        Some(list) => {
            if let Some(missing) = list.iter().find(|n| !gt_set.contains(n.as_str())) {
                return Err(Error::format(
                    gt_dir.join(format!("{missing}.txt")),
                    "a frame of the --frames list has no ground-truth file",
                ));
            }
            let mut names = list.to_vec();
            frame_order(&mut names);
            names
        }
    };
    let name_set: std::collections::BTreeSet<&str> = names.iter().map(String::as_str).collect();
    let mut loaded = Loaded {
        names: names.clone(),
        frames: Vec::with_capacity(names.len()),
        unused_det: d
            .iter()
            .filter(|n| !name_set.contains(n.as_str()))
            .cloned()
            .collect(),
        without_det: Vec::new(),
    };
    for name in &names {
        let mut frame = Frame::default();
        let gp: PathBuf = gt_dir.join(format!("{name}.txt"));
        frame.gt = read_label_file(&gp)?;
        if let Some(i) = frame.gt.iter().position(|o| o.score.is_some()) {
            return Err(Error::format(
                &gp,
                format!("line {}: a ground-truth line has 15 fields, got 16", i + 1),
            ));
        }
        let dp = det_dir.join(format!("{name}.txt"));
        if det_set.contains(name.as_str()) {
            frame.det = read_label_file(&dp)?;
            if let Some(i) = frame.det.iter().position(|o| o.score.is_none()) {
                return Err(Error::format(
                    &dp,
                    format!(
                        "line {}: a detection line needs 16 fields (the score), got 15",
                        i + 1
                    ),
                ));
            }
        } else {
            loaded.without_det.push(name.clone());
        }
        loaded.frames.push(frame);
    }
    Ok(loaded)
}

fn pick(r: &EvalResult, c: usize, l: usize, m: usize, k: usize, avg: Average) -> f64 {
    let cv = r.get(c, l, m, k);
    match avg {
        Average::R11 => cv.ap_r11,
        Average::R40 => cv.ap_r40,
    }
}

fn pick_aos(r: &EvalResult, c: usize, l: usize, m: usize, k: usize, avg: Average) -> Option<f64> {
    let cv = r.get(c, l, m, k);
    match avg {
        Average::R11 => cv.aos_r11,
        Average::R40 => cv.aos_r40,
    }
}

/// The official devkit's layout, one block per class and overlap set:
///
/// ```text
/// Car AP_R40@0.70, 0.70, 0.70:
/// bbox AP:90.1234, 80.1234, 70.1234
/// bev  AP:…
/// 3d   AP:…
/// aos  AP:…          (when computed)
/// ```
pub fn render_text(r: &EvalResult, avg: Average) -> String {
    let tag = match avg {
        Average::R11 => "AP",
        Average::R40 => "AP_R40",
    };
    let mut s = String::new();
    for (c, class) in r.params.classes.iter().enumerate() {
        for (k, set) in r.params.overlap_sets.iter().enumerate() {
            let o = set.min_overlaps(*class);
            s.push_str(&format!(
                "{} {tag}@{:.2}, {:.2}, {:.2}:\n",
                class.name(),
                o[0],
                o[1],
                o[2]
            ));
            for (m, metric) in r.params.metrics.iter().enumerate() {
                let v: Vec<String> = (0..3)
                    .map(|l| format!("{:.4}", pick(r, c, l, m, k, avg)))
                    .collect();
                s.push_str(&format!("{:<4} AP:{}\n", metric.name(), v.join(", ")));
            }
            if let Some(m) = r.params.metrics.iter().position(|&m| m == Metric::Bbox) {
                if r.aos {
                    let v: Vec<String> = (0..3)
                        .map(|l| format!("{:.2}", pick_aos(r, c, l, m, k, avg).unwrap_or(0.0)))
                        .collect();
                    s.push_str(&format!("aos  AP:{}\n", v.join(", ")));
                }
            }
        }
    }
    s
}

/// The same numbers as JSON (schema [`EVAL_SCHEMA`] version [`EVAL_SCHEMA_VERSION`]).
pub fn render_json(r: &EvalResult, avg: Average, loaded: Option<&Loaded>) -> String {
    let mut results = Vec::new();
    for (c, class) in r.params.classes.iter().enumerate() {
        for (k, set) in r.params.overlap_sets.iter().enumerate() {
            let mut entry = serde_json::Map::new();
            entry.insert("class".into(), class.name().into());
            entry.insert(
                "overlap_set".into(),
                match set {
                    OverlapSet::Strict => "strict",
                    OverlapSet::Loose => "loose",
                }
                .into(),
            );
            entry.insert(
                "min_overlaps".into(),
                serde_json::json!(set.min_overlaps(*class)),
            );
            for (m, metric) in r.params.metrics.iter().enumerate() {
                let v: Vec<f64> = (0..3).map(|l| pick(r, c, l, m, k, avg)).collect();
                entry.insert(metric.name().into(), serde_json::json!(v));
                if *metric == Metric::Bbox && r.aos {
                    let a: Vec<f64> = (0..3)
                        .map(|l| pick_aos(r, c, l, m, k, avg).unwrap_or(0.0))
                        .collect();
                    entry.insert("aos".into(), serde_json::json!(a));
                }
            }
            results.push(serde_json::Value::Object(entry));
        }
    }
    let mut top = serde_json::Map::new();
    top.insert("schema".into(), EVAL_SCHEMA.into());
    top.insert("schema_version".into(), EVAL_SCHEMA_VERSION.into());
    top.insert(
        "average".into(),
        match avg {
            Average::R11 => "R11",
            Average::R40 => "R40",
        }
        .into(),
    );
    top.insert("difficulties".into(), serde_json::json!(DIFFICULTIES));
    top.insert("frames".into(), r.num_frames.into());
    if let Some(l) = loaded {
        top.insert(
            "unused_detection_files".into(),
            serde_json::json!(l.unused_det),
        );
        top.insert(
            "frames_without_det".into(),
            serde_json::json!(l.without_det),
        );
    }
    top.insert("aos_computed".into(), r.aos.into());
    top.insert("results".into(), serde_json::Value::Array(results));
    let mut s = serde_json::to_string_pretty(&serde_json::Value::Object(top)).expect("json");
    s.push('\n');
    s
}
