//! Inference and the KITTI metric (spec/evaluation.md): hand-computed APs, the shipped
//! KITTI-format sample (and its generator), the command line, bad input, and
//! invariants of the decoding and the NMS.

use std::path::{Path, PathBuf};
use std::process::Command;

use liga_ref::box_coder::{encode, limit_period, BoxCoderParams};
use liga_ref::boxes::{Box3d, KittiLabel};
use liga_ref::eval::decode::{decode_detections, decode_detections_backward, DecodeParams};
use liga_ref::eval::kitti_eval::op::kitti_like_calib;
use liga_ref::eval::kitti_eval::{evaluate, EvalClass, EvalParams, Frame, OverlapSet};
use liga_ref::eval::kitti_label::{
    alpha_of, format_line, image_box, parse_calib_text, parse_line, KittiObject,
};
use liga_ref::eval::nms::{candidate_order, nms_bev, nms_iou, NmsParams};
use liga_ref::eval::overlap::{bev_iou, eval_frame_box, Metric};
use liga_ref::eval::report::{read_dirs, Average};
use liga_ref::gradcheck::{
    check_adjoint, check_gradient, jvp_by_central_difference, Blocks, FiniteDifference, Tolerance,
};
use liga_ref::iou3d::bev_overlap;
use liga_ref::profile::Profile;
use liga_ref::rng::SeededRng;

fn sample_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/kitti_sample")
}

fn bin() -> &'static str {
    env!("CARGO_BIN_EXE_liga-ref")
}

fn one_class(class: EvalClass) -> EvalParams {
    EvalParams {
        profile: Profile::Upstream,
        classes: vec![class],
        metrics: Metric::ALL.to_vec(),
        overlap_sets: vec![OverlapSet::Strict],
    }
}

/// The worked example of spec/evaluation.md, read from the shipped files
/// `tests/data/kitti_sample/hand/`. Three easy Cars g1, g2, g3 (one frame); detections
/// d1 = g1 (score 0.9), d2 on nothing (0.8), d3 = g2 (0.7, alpha off by π/2).
///
/// By hand:
/// * pass 1: g1 takes d1 (0.9), g2 takes d3 (0.7), g3 nothing → TP scores [0.9, 0.7];
/// * thresholds, N = 3: i = 0: l = 1/3, r = 2/3, c = 0, (r − c) < (c − l) is false →
///   keep 0.9, c = 0.025; i = 1 is the last → keep 0.7. Two thresholds;
/// * pass 2 at 0.9: {d1} → TP 1, FP 0 → p = 1; at 0.7: {d1, d2, d3} → TP 2, FP 1 → p = 2/3;
/// * interpolated p̂ = [1, 2/3, 0, …, 0] (41 slots);
/// * R11 = (p̂_0 + p̂_4 + … + p̂_40)/11 · 100 = 1/11 · 100 = 9.0909…;
///   R40 = (p̂_1 + … + p̂_40)/40 · 100 = (2/3)/40 · 100 = 1.6666…;
/// * AOS: at 0.9 similarity 1 → a = 1; at 0.7 similarity 1 + (1 + cos(π/2))/2 = 1.5 over
///   TP + FP = 3 → a = 0.5; AOS R11 = 9.0909…, AOS R40 = 0.5/40 · 100 = 1.25.
///
/// The same numbers hold for every difficulty (all three Cars are easy) and for bbox,
/// BEV and 3D (detections equal their GT boxes; d2 overlaps nothing).
#[test]
fn hand_computed_ap_r11_and_r40() {
    let hand = sample_dir().join("hand");
    let loaded = read_dirs(&hand.join("label_2"), &hand.join("det"), None).unwrap();
    let r = evaluate(&one_class(EvalClass::Car), &loaded.frames).unwrap();
    let r11 = 1.0 / 11.0 * 100.0;
    let r40 = (2.0 / 3.0) / 40.0 * 100.0;
    for l in 0..3 {
        for m in 0..3 {
            let c = r.get(0, l, m, 0);
            assert_eq!(c.thresholds, vec![0.9, 0.7], "level {l} metric {m}");
            assert_eq!(c.counts, vec![[1, 0, 2], [2, 1, 1]], "level {l} metric {m}");
            assert_eq!(c.precision[0], 1.0);
            assert_eq!(c.precision[1], 2.0 / 3.0);
            assert!(c.precision[2..].iter().all(|&p| p == 0.0));
            assert!((c.ap_r11 - r11).abs() < 1e-12, "R11 {} vs {r11}", c.ap_r11);
            assert!((c.ap_r40 - r40).abs() < 1e-12, "R40 {} vs {r40}", c.ap_r40);
        }
        let bbox = r.get(0, l, 0, 0);
        assert!((bbox.aos_r11.unwrap() - r11).abs() < 1e-12);
        assert!((bbox.aos_r40.unwrap() - 1.25).abs() < 1e-12);
        assert_eq!(r.get(0, l, 1, 0).aos_r40, None, "AOS only for bbox");
    }
}

/// N perfect detections with N < 40 counted GTs: the curve is compressed, R40 =
/// (N − 1)/40 · 100 and R11 = 100/11 for N <= 4 (only slot 0 of slots 0, 4, … is 1);
/// with N = 80 every slot is 1: both averages are exactly 100.
#[test]
fn perfect_detections_compressed_and_full_curves() {
    for n in [1usize, 2, 3, 4, 80] {
        let mut frames = Vec::new();
        for i in 0..n {
            let g = parse_line(&format!(
                "Car 0 0 0 100 100 200 200 1.5 1.6 3.9 {} 1.6 20 0",
                i as f64 * 10.0
            ))
            .unwrap();
            let mut d = g.clone();
            d.score = Some(1.0 - i as f64 / 1000.0);
            frames.push(Frame {
                gt: vec![g],
                det: vec![d],
            });
        }
        let r = evaluate(&one_class(EvalClass::Car), &frames).unwrap();
        let c = r.get(0, 1, 2, 0);
        if n < 40 {
            assert_eq!(c.num_thresholds, n);
            assert!(
                (c.ap_r40 - (n as f64 - 1.0) / 40.0 * 100.0).abs() < 1e-12,
                "{n}"
            );
            assert!((c.ap_r11 - 100.0 / 11.0).abs() < 1e-12, "{n}");
        } else {
            assert_eq!(c.num_thresholds, 41);
            assert_eq!(c.ap_r40, 100.0);
            assert_eq!(c.ap_r11, 100.0);
        }
    }
}

/// The evaluation frame `(x, z, −y)_cam` gives the same BEV IoU as the pseudo-LiDAR boxes
/// of `crate::boxes` (a rigid relabelling), to 1e-12.
#[test]
fn evaluation_frame_matches_the_pseudo_lidar_frame() {
    let mut rng = SeededRng::new(12);
    for _ in 0..300 {
        let a = KittiLabel {
            h: rng.uniform(1.0, 2.0),
            w: rng.uniform(0.5, 2.0),
            l: rng.uniform(0.5, 5.0),
            x: rng.uniform(-20.0, 20.0),
            y: rng.uniform(1.0, 2.0),
            z: rng.uniform(5.0, 50.0),
            ry: rng.uniform(-3.2, 3.2),
        };
        let mut b = a;
        b.x += rng.uniform(-1.0, 1.0);
        b.z += rng.uniform(-1.0, 1.0);
        b.l *= rng.uniform(0.8, 1.2);
        b.ry += rng.uniform(-0.5, 0.5);
        let ours = bev_iou(&eval_frame_box(&a), &eval_frame_box(&b));
        let (la, lb) = (Box3d::from_kitti(&a), Box3d::from_kitti(&b));
        let i = bev_overlap(&la, &lb);
        let theirs = i / (la.dx * la.dy + lb.dx * lb.dy - i);
        assert!((ours - theirs).abs() < 1e-12, "{ours} vs {theirs}");
    }
}

// ---------------------------------------------------------------- the shipped sample

/// The sample's calibration file: round values of our own with KITTI's magnitudes and
/// layout (P0..P3, R0_rect, Tr_velo_to_cam, Tr_imu_to_velo).
const CALIB: &str = "P0: 720 0 610 0 0 720 173 0 0 0 1 0
P1: 720 0 610 -388.8 0 720 173 0 0 0 1 0
P2: 720 0 610 45 0 720 173 0.2 0 0 1 0.003
P3: 720 0 610 -343.8 0 720 173 0.2 0 0 1 0.003
R0_rect: 1 0 0 0 1 0 0 0 1
Tr_velo_to_cam: 0 -1 0 -0.004 0 0 -1 -0.076 1 0 0 -0.272
Tr_imu_to_velo: 1 0 0 -0.81 0 1 0 0.32 0 0 1 -0.8
";

const IMAGE: [f64; 2] = [1242.0, 375.0];

/// The GT objects of the sample, per frame: `(class, truncated, occluded, [h, w, l, x,
/// y, z, ry])`; DontCare regions are given by their 2D box in the last slot instead.
type GtSpec = (&'static str, f64, i64, [f64; 7]);

fn sample_gt() -> Vec<Vec<GtSpec>> {
    vec![
        vec![
            ("Car", 0.0, 0, [1.52, 1.63, 3.88, -3.2, 1.68, 14.5, 1.62]),
            ("Car", 0.0, 0, [1.45, 1.6, 4.1, 2.8, 1.72, 22.3, -1.55]),
            ("Car", 0.2, 1, [1.58, 1.7, 4.3, -8.5, 1.8, 31.0, 0.05]),
            ("Van", 0.0, 0, [2.1, 1.95, 5.0, 6.4, 1.75, 35.0, -1.58]),
            ("Pedestrian", 0.0, 0, [1.76, 0.62, 0.85, 1.3, 1.7, 9.8, 0.2]),
            (
                "DontCare",
                -1.0,
                -1,
                [880.0, 160.0, 960.0, 190.0, 0.0, 0.0, 0.0],
            ),
        ],
        vec![
            (
                "Pedestrian",
                0.0,
                1,
                [1.7, 0.6, 0.8, -1.8, 1.66, 12.1, -0.6],
            ),
            (
                "Pedestrian",
                0.0,
                0,
                [1.82, 0.66, 0.9, 4.5, 1.71, 18.4, 2.9],
            ),
            ("Cyclist", 0.0, 0, [1.75, 0.58, 1.78, -4.0, 1.6, 15.2, 1.4]),
            (
                "Person_sitting",
                0.0,
                0,
                [1.25, 0.6, 0.9, 3.1, 1.7, 8.6, -1.2],
            ),
            ("Car", 0.0, 2, [1.5, 1.62, 3.95, -9.0, 1.85, 40.0, 1.57]),
        ],
        vec![
            ("Car", 0.4, 1, [1.47, 1.58, 3.7, -6.0, 1.7, 7.5, 1.8]),
            ("Cyclist", 0.0, 1, [1.72, 0.55, 1.7, 2.2, 1.62, 20.5, -1.5]),
            (
                "DontCare",
                -1.0,
                -1,
                [300.0, 170.0, 340.0, 185.0, 0.0, 0.0, 0.0],
            ),
        ],
        vec![],
    ]
}

fn round_to(v: f64, digits: i32) -> f64 {
    let s = 10f64.powi(digits);
    (v * s).round() / s
}

fn gt_object(spec: &GtSpec) -> KittiObject {
    let calib = kitti_like_calib();
    let (name, trunc, occ, b) = *spec;
    if name == "DontCare" {
        return parse_line(&format!(
            "DontCare -1 -1 -10 {} {} {} {} -1 -1 -1 -1000 -1000 -1000 -10",
            b[0], b[1], b[2], b[3]
        ))
        .unwrap();
    }
    let label = KittiLabel::from_array(b);
    let bbox = image_box(&calib, &label, Some(IMAGE), name).unwrap();
    KittiObject {
        name: name.to_string(),
        truncated: trunc,
        occluded: occ,
        alpha: round_to(alpha_of(&label), 2),
        bbox: bbox.map(|v| round_to(v, 2)),
        label,
        score: None,
    }
}

/// Detections derived from the GT by a seeded perturbation: every object but the hard
/// Car of frame 1 is found (Van as Car, Person_sitting as Pedestrian), centres moved by
/// up to 0.3 m, sizes by 5 %, yaw by 0.15 rad; plus false positives. Values are rounded
/// as upstream writes them (4 decimals for alpha and the 2D box, 6 for the 3D box, 8
/// for the score).
fn sample_det(frame: usize, gts: &[GtSpec], rng: &mut SeededRng) -> Vec<KittiObject> {
    let calib = kitti_like_calib();
    let mut out = Vec::new();
    let mut push = |name: &str, k: KittiLabel, score: f64| {
        let k = KittiLabel::from_array(k.to_array().map(|v| round_to(v, 6)));
        let bbox = image_box(&calib, &k, Some(IMAGE), name).unwrap();
        out.push(KittiObject {
            name: name.to_string(),
            truncated: -1.0,
            occluded: -1,
            alpha: round_to(alpha_of(&k), 4),
            bbox: bbox.map(|v| round_to(v, 4)),
            label: k,
            score: Some(round_to(score, 8)),
        });
    };
    for (i, g) in gts.iter().enumerate() {
        if g.0 == "DontCare" || (frame == 1 && i == 4) {
            continue;
        }
        let b = g.3;
        let k = KittiLabel {
            h: b[0] * rng.uniform(0.95, 1.05),
            w: b[1] * rng.uniform(0.95, 1.05),
            l: b[2] * rng.uniform(0.95, 1.05),
            x: b[3] + rng.uniform(-0.3, 0.3),
            y: b[4] + rng.uniform(-0.05, 0.05),
            z: b[5] + rng.uniform(-0.3, 0.3),
            ry: b[6] + rng.uniform(-0.15, 0.15),
        };
        let name = match g.0 {
            "Van" => "Car",
            "Person_sitting" => "Pedestrian",
            n => n,
        };
        push(name, k, rng.uniform(0.4, 0.98));
    }
    let fps = [1usize, 0, 1, 2][frame];
    for _ in 0..fps {
        let k = KittiLabel {
            h: 1.5,
            w: 1.6,
            l: 3.9,
            x: rng.uniform(-10.0, 10.0),
            y: 1.7,
            z: rng.uniform(10.0, 45.0),
            ry: rng.uniform(-3.1, 3.1),
        };
        push("Car", k, rng.uniform(0.05, 0.6));
    }
    out
}

/// The sample's files: `(relative path, contents)`.
fn sample_files() -> Vec<(String, String)> {
    let mut files = Vec::new();
    let mut rng = SeededRng::new(20211011);
    let text =
        |objs: &[KittiObject]| -> String { objs.iter().map(|o| format_line(o) + "\n").collect() };
    for (f, gts) in sample_gt().iter().enumerate() {
        let name = format!("{f:06}.txt");
        let gt: Vec<KittiObject> = gts.iter().map(gt_object).collect();
        files.push((format!("label_2/{name}"), text(&gt)));
        files.push((format!("calib/{name}"), CALIB.to_string()));
        files.push((format!("det/{name}"), text(&sample_det(f, gts, &mut rng))));
    }
    // The worked example: one frame, three Cars, detections 0.9 / 0.8 / 0.7.
    let car = |x: f64, x1: f64| {
        format!(
            "Car 0 0 0 {x1} 150 {} 200 1.5 2 4 {x} 1.65 20 0",
            x1 + 100.0
        )
    };
    let hand_gt = [car(-6.0, 300.0), car(0.0, 500.0), car(6.0, 700.0)].join("\n") + "\n";
    let hand_det = [
        "Car -1 -1 0 300 150 400 200 1.5 2 4 -6 1.65 20 0 0.9",
        "Car -1 -1 0 1000 150 1100 200 1.5 2 4 20 1.65 20 0 0.8",
        "Car -1 -1 1.5707963267948966 500 150 600 200 1.5 2 4 0 1.65 20 0 0.7",
    ]
    .join("\n")
        + "\n";
    files.push(("hand/label_2/000000.txt".into(), hand_gt));
    files.push(("hand/det/000000.txt".into(), hand_det));
    files
}

/// The committed sample is exactly what `sample_files` writes (set
/// `LIGA_REF_WRITE_KITTI_SAMPLE=1` to rewrite it after changing the generator).
#[test]
fn shipped_kitti_sample_matches_its_generator() {
    let root = sample_dir();
    let write = std::env::var("LIGA_REF_WRITE_KITTI_SAMPLE").is_ok_and(|v| v == "1");
    for (rel, text) in sample_files() {
        let p = root.join(&rel);
        if write {
            std::fs::create_dir_all(p.parent().unwrap()).unwrap();
            std::fs::write(&p, &text).unwrap();
        }
        let got = std::fs::read_to_string(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
        assert_eq!(got, text, "{rel} differs from the generator");
    }
}

#[test]
fn sample_calibration_reads_and_projects() {
    let c = parse_calib_text(Path::new("calib.txt"), CALIB).unwrap();
    assert_eq!(c.p2, kitti_like_calib().p2);
    assert!(c.r0_rect.is_some() && c.tr_velo_to_cam.is_some());
    // A point on the optical axis projects to the principal point shifted by P2's
    // translation: u = (610 z + 45) / (z + 0.003).
    let (u, v, d) = c.project([0.0, 0.0, 10.0]);
    assert!(
        (u - (6100.0 + 45.0) / 10.003).abs() < 1e-12 && (v - (1730.0 + 0.2) / 10.003).abs() < 1e-12
    );
    assert_eq!(d, 10.003);
    let e = parse_calib_text(Path::new("bad.txt"), "P2: 1 2 3\n")
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("bad.txt") && e.contains("line 1") && e.contains("12 numbers"),
        "{e}"
    );
    assert!(parse_calib_text(Path::new("x"), "P0: 1 0 0 0 0 1 0 0 0 0 1 0\n").is_err());
}

#[test]
fn sample_evaluates_with_every_class_present() {
    let root = sample_dir();
    let loaded = read_dirs(&root.join("label_2"), &root.join("det"), None).unwrap();
    assert_eq!(loaded.frames.len(), 4);
    assert!(loaded.unused_det.is_empty() && loaded.without_det.is_empty());
    let r = evaluate(&EvalParams::for_profile(Profile::Upstream), &loaded.frames).unwrap();
    assert!(r.aos);
    // Car moderate, strict, 3D: some TP (the perturbation keeps most cars above 0.7 in
    // 2D only), and every AP lies in [0, 100].
    for c in &r.curves {
        assert!((0.0..=100.0).contains(&c.ap_r11) && (0.0..=100.0).contains(&c.ap_r40));
    }
    assert!(
        r.get(0, 1, 0, 0).ap_r40 > 0.0,
        "Car bbox moderate must find the cars"
    );
}

// ---------------------------------------------------------------- the command line

fn run(args: &[&str]) -> (i32, String, String) {
    let out = Command::new(bin()).args(args).output().unwrap();
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn eval_command_on_the_sample_prints_the_devkit_table_and_json() {
    let root = sample_dir();
    let (gt, det) = (root.join("label_2"), root.join("det"));
    let (code, out, err) = run(&[
        "eval",
        "--gt",
        gt.to_str().unwrap(),
        "--det",
        det.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
    assert!(out.contains("Car AP_R40@0.70, 0.70, 0.70:"), "{out}");
    assert!(out.contains("Pedestrian AP_R40@0.50, 0.25, 0.25:"), "{out}");
    assert!(out.contains("aos  AP:"), "{out}");
    let (code, out, _) = run(&[
        "eval",
        "--gt",
        gt.to_str().unwrap(),
        "--det",
        det.to_str().unwrap(),
        "--metric",
        "r11",
        "--json",
    ]);
    assert_eq!(code, 0);
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["schema"], "liga-ref-eval");
    assert_eq!(v["average"], "R11");
    assert_eq!(v["results"].as_array().unwrap().len(), 6);
    // The JSON carries the same numbers as the library.
    let loaded = read_dirs(&gt, &det, None).unwrap();
    let r = evaluate(&EvalParams::for_profile(Profile::Upstream), &loaded.frames).unwrap();
    let car_3d_hard = v["results"][0]["3d"][2].as_f64().unwrap();
    assert_eq!(car_3d_hard, r.get(0, 2, 2, 0).ap_r11);
    let _ = Average::R40;
}

fn temp_dir(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("liga_ref_eval_{tag}_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(d.join("gt")).unwrap();
    std::fs::create_dir_all(d.join("det")).unwrap();
    d
}

const GT_LINE: &str =
    "Car 0.00 0 -1.58 587.01 173.33 654.12 220.12 1.65 1.67 3.64 -0.65 1.71 46.70 -1.59";

#[test]
fn bad_input_is_exit_2_naming_file_and_line() {
    // A missing directory.
    let (code, _, err) = run(&["eval", "--gt", "/no/such/dir", "--det", "/no/such/dir"]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("/no/such/dir"), "{err}");
    let cases: [(&str, &str, &str); 5] = [
        ("fields", "Car 0 0 0 1 2 3 4 5", "got 9"),
        ("nan", &GT_LINE.replace("1.65", "nan"), "not finite"),
        ("negative", &GT_LINE.replace("1.67", "-1.67"), "must be > 0"),
        ("score", &format!("{GT_LINE} 0.5"), "but line 1 has 15"),
        (
            "occluded",
            &GT_LINE.replace(" 0 -1.58", " x -1.58"),
            "occluded",
        ),
    ];
    for (tag, line, want) in cases {
        let d = temp_dir(tag);
        std::fs::write(d.join("gt/000000.txt"), format!("{GT_LINE}\n{line}\n")).unwrap();
        std::fs::write(d.join("det/000000.txt"), format!("{GT_LINE} 0.9\n")).unwrap();
        let (code, _, err) = run(&[
            "eval",
            "--gt",
            d.join("gt").to_str().unwrap(),
            "--det",
            d.join("det").to_str().unwrap(),
        ]);
        assert_eq!(code, 2, "{tag}: {err}");
        assert!(
            err.contains("000000.txt") && err.contains("line 2") && err.contains(want),
            "{tag}: {err}"
        );
        let _ = std::fs::remove_dir_all(&d);
    }
    // A detection line without a score.
    let d = temp_dir("noscore");
    std::fs::write(d.join("gt/000000.txt"), format!("{GT_LINE}\n")).unwrap();
    std::fs::write(d.join("det/000000.txt"), format!("{GT_LINE}\n")).unwrap();
    let (code, _, err) = run(&[
        "eval",
        "--gt",
        d.join("gt").to_str().unwrap(),
        "--det",
        d.join("det").to_str().unwrap(),
    ]);
    assert_eq!(code, 2);
    assert!(
        err.contains("det") && err.contains("line 1") && err.contains("16 fields"),
        "{err}"
    );
    // An empty ground-truth directory.
    std::fs::remove_file(d.join("gt/000000.txt")).unwrap();
    let (code, _, err) = run(&[
        "eval",
        "--gt",
        d.join("gt").to_str().unwrap(),
        "--det",
        d.join("det").to_str().unwrap(),
    ]);
    assert_eq!(code, 2);
    assert!(err.contains("no ground-truth label files"), "{err}");
    let _ = std::fs::remove_dir_all(&d);
}

/// The frames are exactly the ground-truth frames, as the devkit and the authors'
/// `eval.py` count: a detection file for a frame without a GT file is not a frame (it
/// used to be read as a frame of pure false positives); a GT file without a detection
/// file is a frame with no detections.
#[test]
fn only_ground_truth_frames_are_evaluated() {
    let d = temp_dir("nogt");
    std::fs::write(d.join("gt/000000.txt"), format!("{GT_LINE}\n")).unwrap();
    std::fs::write(d.join("det/000000.txt"), format!("{GT_LINE} 0.5\n")).unwrap();
    std::fs::write(
        d.join("det/000001.txt"),
        format!("{GT_LINE} 0.9\n{GT_LINE} 0.8\n"),
    )
    .unwrap();
    std::fs::write(d.join("gt/000002.txt"), format!("{GT_LINE}\n")).unwrap();
    let loaded = read_dirs(&d.join("gt"), &d.join("det"), None).unwrap();
    assert_eq!(loaded.names, vec!["000000", "000002"]);
    assert_eq!(loaded.unused_det, vec!["000001"]);
    assert_eq!(loaded.without_det, vec!["000002"]);
    let r = evaluate(&one_class(EvalClass::Car), &loaded.frames).unwrap();
    // Two counted GTs, one TP (0.5), no FP: the unused file's two detections do not count.
    let c = r.get(0, 1, 0, 0);
    assert_eq!(c.thresholds, vec![0.5]);
    assert_eq!(c.counts, vec![[1, 0, 1]]);
    // The command warns about both, with the count and the names, on stderr.
    let (code, out, err) = run(&[
        "eval",
        "--gt",
        d.join("gt").to_str().unwrap(),
        "--det",
        d.join("det").to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
    assert!(
        err.contains("1 detection file(s) belong to no evaluated frame") && err.contains("000001"),
        "{err}"
    );
    assert!(
        err.contains("1 frame(s) have no detection file") && err.contains("000002"),
        "{err}"
    );
    assert!(out.starts_with("2 frames"), "{out}");
    // With the list, exactly the listed frames; a listed frame without GT is an error.
    std::fs::write(d.join("val.txt"), "000002\n\n000000\n").unwrap();
    let listed: Vec<String> = vec!["000002".into(), "000000".into()];
    let loaded = read_dirs(&d.join("gt"), &d.join("det"), Some(&listed)).unwrap();
    assert_eq!(loaded.names, vec!["000000", "000002"]);
    let only: Vec<String> = vec!["000002".into()];
    let loaded = read_dirs(&d.join("gt"), &d.join("det"), Some(&only)).unwrap();
    assert_eq!(loaded.names, vec!["000002"]);
    assert_eq!(loaded.unused_det, vec!["000000", "000001"]);
    let (code, out, err) = run(&[
        "eval",
        "--gt",
        d.join("gt").to_str().unwrap(),
        "--det",
        d.join("det").to_str().unwrap(),
        "--frames",
        d.join("val.txt").to_str().unwrap(),
        "--json",
    ]);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["frames"], 2);
    assert_eq!(v["unused_detection_files"], serde_json::json!(["000001"]));
    assert_eq!(v["frames_without_det"], serde_json::json!(["000002"]));
    std::fs::write(d.join("bad.txt"), "000000\n000003\n").unwrap();
    let (code, _, err) = run(&[
        "eval",
        "--gt",
        d.join("gt").to_str().unwrap(),
        "--det",
        d.join("det").to_str().unwrap(),
        "--frames",
        d.join("bad.txt").to_str().unwrap(),
    ]);
    assert_eq!(code, 2);
    assert!(
        err.contains("000003.txt") && err.contains("--frames"),
        "{err}"
    );
    std::fs::write(d.join("twice.txt"), "000000\n000000\n").unwrap();
    let e = liga_ref::eval::report::read_frame_list(&d.join("twice.txt"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("line 2") && e.contains("twice"), "{e}");
    let _ = std::fs::remove_dir_all(&d);
}

/// Frame order is numeric where every name is a number, by name otherwise.
#[test]
fn frames_are_ordered_numerically_when_names_are_numbers() {
    use liga_ref::eval::report::frame_order;
    let mut n: Vec<String> = ["10", "9", "000011", "0100", "2"]
        .map(String::from)
        .to_vec();
    frame_order(&mut n);
    assert_eq!(n, ["2", "9", "10", "000011", "0100"]);
    let mut m: Vec<String> = ["10", "9", "a"].map(String::from).to_vec();
    frame_order(&mut m);
    assert_eq!(m, ["10", "9", "a"]);
}

/// `--average` chooses the average (`--metric` still works); the text report prints both
/// overlap sets of every class, as the authors' report does.
#[test]
fn average_flag_and_both_overlap_sets_in_the_text_report() {
    let root = sample_dir();
    let gt = root.join("label_2");
    let det = root.join("det");
    let args = |flag: &str, avg: &str| {
        run(&[
            "eval",
            "--gt",
            gt.to_str().unwrap(),
            "--det",
            det.to_str().unwrap(),
            flag,
            avg,
        ])
    };
    let (code, by_average, err) = args("--average", "r11");
    assert_eq!(code, 0, "{err}");
    let (code, by_metric, _) = args("--metric", "r11");
    assert_eq!(code, 0);
    assert_eq!(by_average, by_metric);
    for header in [
        "Car AP@0.70, 0.70, 0.70:",
        "Car AP@0.70, 0.50, 0.50:",
        "Pedestrian AP@0.50, 0.50, 0.50:",
        "Pedestrian AP@0.50, 0.25, 0.25:",
        "Cyclist AP@0.50, 0.50, 0.50:",
        "Cyclist AP@0.50, 0.25, 0.25:",
    ] {
        assert!(
            by_average.contains(header),
            "{header} missing:\n{by_average}"
        );
    }
    let (_, r40, _) = args("--average", "r40");
    assert!(r40.contains("Car AP_R40@0.70, 0.50, 0.50:"), "{r40}");
}

// ---------------------------------------------------------------- decoding and NMS

/// Decoding the Eq. S1 code of a box against an anchor, with the direction bin of the
/// box's heading, gives the box back (heading modulo 2π); upstream headings lie in
/// [θ_0, θ_0 + 2π), paper headings in [−π, π).
#[test]
fn decode_inverts_encode_with_the_direction_bin() {
    let mut rng = SeededRng::new(5);
    for profile in Profile::ALL {
        let p = DecodeParams::for_profile(profile);
        for _ in 0..200 {
            let a = Box3d::from_array([
                rng.uniform(2.0, 50.0),
                rng.uniform(-20.0, 20.0),
                -1.0,
                3.9,
                1.6,
                1.56,
                if rng.uniform01() < 0.5 { 0.0 } else { 1.57 },
            ]);
            let g = Box3d::from_array([
                a.x + rng.uniform(-1.0, 1.0),
                a.y + rng.uniform(-1.0, 1.0),
                -0.8,
                4.1,
                1.7,
                1.5,
                rng.uniform(-3.1, 3.1),
            ]);
            let codes = encode(&BoxCoderParams::for_profile(profile), &[g], &[a]).unwrap();
            let v = limit_period(g.heading - p.dir_offset, 0.0, 2.0 * std::f64::consts::PI);
            let bin = ((v / std::f64::consts::PI).floor() as usize).min(1);
            let logits = if bin == 0 { [1.0, 0.0] } else { [0.0, 1.0] };
            let d = decode_detections(&p, codes.view(), &[a], &logits, &[0.3]).unwrap();
            let h = d.boxes[0].heading;
            let diff = limit_period(h - g.heading, 0.5, 2.0 * std::f64::consts::PI);
            assert!(diff.abs() < 1e-9, "{profile}: {h} vs {}", g.heading);
            assert!((d.boxes[0].x - g.x).abs() < 1e-9);
            match profile {
                Profile::Upstream => assert!(
                    h >= p.dir_offset && h < p.dir_offset + 2.0 * std::f64::consts::PI,
                    "{h}"
                ),
                Profile::Paper => assert!(
                    (-std::f64::consts::PI..std::f64::consts::PI).contains(&h),
                    "{h}"
                ),
            }
        }
    }
}

/// The greedy NMS's defining properties on random clustered boxes: kept boxes of a class
/// never overlap by more than the threshold, every candidate that was dropped (before
/// the post cut) overlaps an earlier kept box, and the order is by score.
#[test]
fn nms_keeps_a_maximal_non_overlapping_prefix() {
    let p = NmsParams::for_profile(Profile::Upstream);
    for seed in 0..6 {
        let (boxes, scores) =
            liga_ref::eval::nms::op::clustered_boxes(&mut SeededRng::new(seed), 96, 2);
        let kept = nms_bev(&p, &boxes, &scores, 2).unwrap();
        for k in 0..2 {
            let col: Vec<f64> = (0..boxes.len()).map(|i| scores[i * 2 + k]).collect();
            let ours: Vec<usize> = kept
                .iter()
                .filter(|x| x.label == k + 1)
                .map(|x| x.index)
                .collect();
            for w in ours.windows(2) {
                assert!(col[w[0]] >= col[w[1]]);
            }
            for (a, &i) in ours.iter().enumerate() {
                for &j in &ours[a + 1..] {
                    assert!(nms_iou(&p, &boxes[i], &boxes[j]) <= p.iou_thresh);
                }
            }
            let order = candidate_order(&p, &col);
            for &c in &order {
                if !ours.contains(&c) {
                    let rank = order.iter().position(|&x| x == c).unwrap();
                    assert!(
                        order[..rank].iter().any(|&e| ours.contains(&e)
                            && nms_iou(&p, &boxes[e], &boxes[c]) > p.iou_thresh),
                        "box {c} dropped without a suppressor"
                    );
                }
            }
        }
    }
}

/// The decoding's backward against central differences and the adjoint identity, both
/// profiles, on inputs away from the direction fix's jumps.
#[test]
fn decode_backward_matches_central_differences_and_adjoint() {
    let mut rng = SeededRng::new(21);
    for profile in Profile::ALL {
        let p = DecodeParams::for_profile(profile);
        let n = 5;
        let c = 3;
        let anchors: Vec<Box3d> = (0..n)
            .map(|i| {
                Box3d::from_array([
                    rng.uniform(5.0, 40.0),
                    rng.uniform(-10.0, 10.0),
                    -1.0,
                    3.9,
                    1.6,
                    1.56,
                    if i % 2 == 0 { 0.2 } else { 1.8 },
                ])
            })
            .collect();
        let codes: Vec<f64> = (0..n * 7)
            .map(|k| {
                if k % 7 == 6 {
                    rng.uniform(-0.3, 0.3)
                } else {
                    rng.uniform(-0.4, 0.4)
                }
            })
            .collect();
        let dir: Vec<f64> = rng.uniform_vec(n * 2, -2.0, 2.0);
        let x_cls = rng.uniform_vec(n * c, -3.0, 3.0);
        let d_boxes = rng.uniform_vec(n * 7, -1.0, 1.0);
        let d_scores = rng.uniform_vec(n * c, -1.0, 1.0);
        let fwd = |codes: &[f64], cls: &[f64]| {
            let m = ndarray::Array2::from_shape_vec((n, 7), codes.to_vec()).unwrap();
            decode_detections(&p, m.view(), &anchors, &dir, cls).unwrap()
        };
        let base = fwd(&codes, &x_cls);
        let cm = ndarray::Array2::from_shape_vec((n, 7), codes.clone()).unwrap();
        let dbm = ndarray::Array2::from_shape_vec((n, 7), d_boxes.clone()).unwrap();
        let (d_codes, d_cls) = decode_detections_backward(
            &p,
            cm.view(),
            &anchors,
            &base.scores,
            dbm.view(),
            &d_scores,
        )
        .unwrap();
        let loss = |x: &[f64]| {
            let d = fwd(&x[..n * 7], &x[n * 7..]);
            let b: f64 = d
                .boxes
                .iter()
                .flat_map(|b| b.to_array())
                .zip(&d_boxes)
                .map(|(a, g)| a * g)
                .sum();
            let s: f64 = d.scores.iter().zip(&d_scores).map(|(a, g)| a * g).sum();
            b + s
        };
        let x: Vec<f64> = codes.iter().chain(&x_cls).copied().collect();
        let analytic: Vec<f64> = d_codes.iter().chain(&d_cls).copied().collect();
        let blocks = Blocks::new(&[("box_codes", &[n, 7]), ("cls_logits", &[n, c])]);
        check_gradient(
            &format!("decode {profile}"),
            loss,
            &x,
            &analytic,
            &blocks,
            &FiniteDifference::default(),
        )
        .unwrap();
        let u = rng.uniform_vec(x.len(), -1.0, 1.0);
        let flat_out = |x: &[f64]| -> Vec<f64> {
            let d = fwd(&x[..n * 7], &x[n * 7..]);
            d.boxes
                .iter()
                .flat_map(|b| b.to_array())
                .chain(d.scores.iter().copied())
                .collect()
        };
        let j_u = jvp_by_central_difference(flat_out, &x, &u, 1e-6);
        let v: Vec<f64> = d_boxes.iter().chain(&d_scores).copied().collect();
        check_adjoint(
            &format!("decode {profile}"),
            &j_u,
            &v,
            &u,
            &analytic,
            Tolerance::new(1e-9, 1e-8),
        )
        .unwrap();
    }
}

/// Zero anchors decode to zero detections, as `nms-bev` and `kitti-eval` accept empty
/// inputs: every output (and gradient) has extent 0 on its first axis.
#[test]
fn decode_detections_accepts_zero_anchors() {
    let op = liga_ref::registry::by_name("decode-detections").unwrap();
    for profile in Profile::ALL {
        let params = op.default_params(profile);
        let mut inputs = liga_ref::tensor::TensorMap::new();
        let empty = |cols: usize| ndarray::ArrayD::<f64>::zeros(ndarray::IxDyn(&[0, cols]));
        inputs.insert("anchors".into(), empty(7));
        inputs.insert("box_codes".into(), empty(7));
        inputs.insert("dir_logits".into(), empty(2));
        inputs.insert("cls_logits".into(), empty(3));
        let out = liga_ref::registry::run_checked_owned(op, &params, &inputs, "empty").unwrap();
        assert_eq!(out["boxes"].shape(), [0, 7]);
        assert_eq!(out["dir_bins"].shape(), [0]);
        assert_eq!(out["scores"].shape(), [0, 3]);
        inputs.insert("d_boxes".into(), empty(7));
        inputs.insert("d_scores".into(), empty(3));
        let out = liga_ref::registry::run_checked_owned(op, &params, &inputs, "empty").unwrap();
        assert_eq!(out["d_box_codes"].shape(), [0, 7]);
        assert_eq!(out["d_cls_logits"].shape(), [0, 3]);
        // A class count still has to be given: (0, 0) logits are refused.
        inputs.insert("cls_logits".into(), empty(0));
        inputs.remove("d_scores");
        inputs.remove("d_boxes");
        assert!(liga_ref::registry::run_checked_owned(op, &params, &inputs, "no C").is_err());
    }
}
