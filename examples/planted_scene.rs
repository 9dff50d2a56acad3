//! A planted scene at paper size, in both profiles: two ground-truth boxes (a car and a
//! pedestrian) on the profile's full anchor set, the target assignment, and what Eq. 2's
//! voxel grid and Eq. 4's foreground mask say about every positive anchor's BEV cell;
//! then `L_det` for random predictions on the same anchors. Exits non-zero if a frame
//! disagrees. The same checks run (on a window of the grid) in `tests/suite/planted_scene.rs`.
//!
//! ```text
//! cargo run --release --example planted_scene
//! ```

// Explicit indices mirror the grid indices (STYLE.md, practice 4).
#![allow(clippy::needless_range_loop)]

use liga_ref::anchors::{anchors_from_tensor, generate, AnchorParams};
use liga_ref::box_coder::decode_one;
use liga_ref::boxes::Box3d;
use liga_ref::det_loss::op::predictions_near_targets;
use liga_ref::det_loss::{backward, forward, DetLossCotangents, DetLossInputs, DetLossParams};
use liga_ref::imitation_mask::{foreground_mask, ForegroundMaskParams};
use liga_ref::profile::Profile;
use liga_ref::rng::SeededRng;
use liga_ref::target_assign::{assign, match_iou, GtBox, TargetAssignParams};
use liga_ref::voxel_grid::{camera_to_lidar, Frame, VoxelGrid};
use ndarray::Array3;

fn main() {
    let boxes = [
        (
            "car",
            Box3d::from_array([20.3, 3.1, -0.9, 3.9, 1.6, 1.5, 0.3]),
            1usize,
        ),
        (
            "pedestrian",
            Box3d::from_array([12.6, -4.45, 0.3, 0.8, 0.6, 1.7, -1.2]),
            2,
        ),
    ];
    let mut failures = 0;
    for profile in Profile::ALL {
        let ap = AnchorParams::for_profile(profile);
        let [n_y, n_x] = ap.grid;
        let anchors_t = generate(&ap).unwrap();
        let (anchors, n_c, n_r) = anchors_from_tensor(anchors_t.view()).unwrap();
        let tp = TargetAssignParams::for_profile(profile);
        let gt: Vec<GtBox> = boxes
            .iter()
            .enumerate()
            .map(|(row, (_, bbox, class))| GtBox {
                row,
                bbox: *bbox,
                class: *class,
            })
            .collect();
        let out = assign(&tp, &anchors, n_c, n_r, &[gt]).unwrap();
        let mp = ForegroundMaskParams::for_profile(profile);
        let mut rows = Array3::zeros((1, boxes.len(), 7));
        for (m, (_, b, _)) in boxes.iter().enumerate() {
            for (k, v) in b.to_array().into_iter().enumerate() {
                rows[[0, m, k]] = v;
            }
        }
        let mask = foreground_mask(rows.view(), &mp).unwrap();
        let voxels = VoxelGrid::for_profile(profile);
        println!("== profile {profile}: BEV grid {n_y} x {n_x} ({:?} anchors, {} per cell), matching {:?}", ap.positions, n_c * n_r, tp.matching);
        println!(
            "   {} anchors; mask grid {:?}; voxel grid BEV {:?}",
            anchors.len(),
            mp.grid,
            voxels.bev_shape()
        );
        for (m, (name, b, class)) in boxes.iter().enumerate() {
            println!(
                "   {name} (row {m}) at ({:.2}, {:.2}), {:.2} x {:.2} m, heading {:.2}:",
                b.x, b.y, b.dx, b.dy, b.heading
            );
            println!(
                "     {:>5} {:>5} {:>3} {:>8} {:>8} {:>7} {:>6} {:>4} {:>10} {:>11}",
                "iy", "ix", "rot", "x", "y", "IoU", "forced", "M_fg", "voxel in", "|decode-gt|"
            );
            for a in 0..anchors.len() {
                if out.labels[[0, a]] <= 0.0 || out.gt_index[[0, a]] != m as f64 {
                    continue;
                }
                let cell = a / (n_c * n_r);
                let (iy, ix, r) = (cell / n_x, cell % n_x, a % n_r);
                let an = &anchors[a];
                let iou = match_iou(tp.matching, an, b);
                let (vx, vy) = match voxels.frame {
                    Frame::Camera => {
                        let l = camera_to_lidar(&voxels.centre(voxels.shape[0] - 1 - iy, 0, ix));
                        (l.x, l.y)
                    }
                    Frame::Lidar => {
                        let p = voxels.centre(ix, iy, 0);
                        (p.x, p.y)
                    }
                };
                let mut t = [0.0; 7];
                for k in 0..7 {
                    t[k] = out.box_targets[[0, a, k]];
                }
                let back = decode_one(&tp.coder, &t, an).to_array();
                let err = back
                    .iter()
                    .zip(b.to_array())
                    .map(|(u, v)| {
                        let d = (u - v).abs();
                        d.min((d - 2.0 * core::f64::consts::PI).abs())
                    })
                    .fold(0.0, f64::max);
                let inside = mask[[0, iy, ix]] == 1.0;
                let voxel_in = b.contains_bev_point(vx, vy);
                let ok = inside
                    && voxel_in
                    && err < 1e-12
                    && (iou >= tp.matched[class - 1] || out.forced[[0, a]] == 1.0);
                failures += usize::from(!ok);
                println!("     {iy:>5} {ix:>5} {r:>3} {:>8.3} {:>8.3} {iou:>7.4} {:>6} {:>4} {:>10} {err:>11.1e}{}", an.x, an.y, out.forced[[0, a]] == 1.0, mask[[0, iy, ix]], voxel_in, if ok { "" } else { "  <-- MISMATCH" });
            }
        }
        // L_det on the same anchors: random predictions near the targets.
        let dp = DetLossParams::for_profile(profile);
        let mut rng = SeededRng::new(7);
        let (cls, codes, dir) =
            predictions_near_targets(&mut rng, &out.labels, &out.box_targets, n_c);
        let x = DetLossInputs {
            cls_logits: cls.view(),
            box_codes: codes.view(),
            dir_logits: dir.view(),
            anchors: &anchors,
            labels: out.labels.view(),
            box_targets: out.box_targets.view(),
        };
        let f = forward(&dp, &x).unwrap();
        let g = backward(
            &dp,
            &x,
            &DetLossCotangents {
                d_l_det: 1.0,
                ..Default::default()
            },
        )
        .unwrap();
        let gmax = g
            .d_cls_logits
            .iter()
            .chain(g.d_box_codes.iter())
            .fold(0.0f64, |m, v| m.max(v.abs()));
        println!("   L_det = {:.6} = {} L_cls {:.6} + {} L_reg^L1 {:.6} + {} L_reg^IoU {:.6} + {} L_dir {:.6}; positives {:?}; normalisers {:?}; max |gradient| {gmax:.3e}",
            f.l_det, dp.weights.cls, f.l_cls, dp.weights.reg_l1, f.l_reg_l1, dp.weights.reg_iou, f.l_reg_iou, dp.weights.dir, f.l_dir, f.num_pos, f.normalisers);
    }
    if failures > 0 {
        eprintln!("{failures} positive anchor(s) disagree across the frames");
        std::process::exit(1);
    }
    println!("every positive anchor agrees with the mask, the voxel grid and its decoded box");
}
