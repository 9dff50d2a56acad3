//! A planted scene: two ground-truth boxes, and the frames of four ops must agree on them
//! in both profiles — the anchors (supp. Sec. 1), the target assignment, Eq. 2's voxel
//! grid and Eq. 4's foreground mask. Spec: `spec/detection_head.md`, "One BEV grid per
//! profile"; `spec/conventions.md`, "One BEV grid per profile".
//!
//! Checked for every positive anchor: its BEV cell is inside the box by the profile's
//! foreground mask; the anchor sits on the mask's cell position (both profiles) and on
//! the voxel grid's cell centre (paper: the same point; upstream: within the
//! corner-aligned drift of 0.1 m); decoding its target gives the planted box back; its IoU
//! with the box reaches the class's matched threshold unless it is a forced match. And
//! every planted box gets a positive.

// Explicit indices mirror the grid indices (STYLE.md, practice 4).
#![allow(clippy::needless_range_loop)]

use liga_ref::anchors::{anchors_from_tensor, bev_grid, generate, AnchorParams};
use liga_ref::box_coder::decode_one;
use liga_ref::boxes::Box3d;
use liga_ref::imitation_mask::{foreground_mask, ForegroundMaskParams};
use liga_ref::profile::Profile;
use liga_ref::target_assign::{assign, match_iou, GtBox, TargetAssignParams};
use liga_ref::voxel_grid::{camera_to_lidar, Frame, VoxelGrid};
use ndarray::{s, Array3};

/// A car and a pedestrian, inside both profiles' ranges.
fn planted() -> Vec<(Box3d, usize)> {
    vec![
        (Box3d::from_array([20.3, 3.1, -0.9, 3.9, 1.6, 1.5, 0.3]), 1),
        (
            Box3d::from_array([12.6, -4.45, 0.3, 0.8, 0.6, 1.7, -1.2]),
            2,
        ),
    ]
}

/// The LiDAR (x, y) of the voxel grid's BEV cell `(iy, ix)` (cell centres of Eq. 2).
fn voxel_cell_centre(grid: &VoxelGrid, iy: usize, ix: usize) -> (f64, f64) {
    match grid.frame {
        // LiDAR y = −x_cam, so BEV row iy is camera-x index n − 1 − iy; LiDAR x = z_cam.
        Frame::Camera => {
            let p = grid.centre(grid.shape[0] - 1 - iy, 0, ix);
            let l = camera_to_lidar(&p);
            (l.x, l.y)
        }
        Frame::Lidar => {
            let p = grid.centre(ix, iy, 0);
            (p.x, p.y)
        }
    }
}

fn check_profile(profile: Profile) {
    let ap = AnchorParams::for_profile(profile);
    let [n_y, n_x] = bev_grid(profile);
    assert_eq!(ap.grid, [n_y, n_x]);
    let mask_params = ForegroundMaskParams::for_profile(profile);
    assert_eq!(
        mask_params.grid,
        vec![n_y, n_x],
        "{profile}: mask and anchors share one grid"
    );
    let voxels = VoxelGrid::for_profile(profile);
    assert_eq!(voxels.bev_shape(), [n_y, n_x]);

    // A 60 × 60-cell window of the profile's own anchor tensor around the boxes (the full
    // grid is paper-size work; the window keeps every anchor value of the full tensor).
    let full = generate(&ap).unwrap();
    let (y0, x0) = (n_y / 2 - 45, 40);
    let window = full
        .slice(s![y0..y0 + 60, x0..x0 + 60, .., .., ..])
        .to_owned();
    let (anchors, n_c, n_r) = anchors_from_tensor(window.view()).unwrap();
    let boxes = planted();
    for (b, _) in &boxes {
        let inside = anchors
            .iter()
            .any(|a| (a.x - b.x).abs() < 1.0 && (a.y - b.y).abs() < 1.0);
        assert!(
            inside,
            "{profile}: the window must contain the planted boxes"
        );
    }
    let gt: Vec<GtBox> = boxes
        .iter()
        .enumerate()
        .map(|(row, (bbox, class))| GtBox {
            row,
            bbox: *bbox,
            class: *class,
        })
        .collect();
    let params = TargetAssignParams::for_profile(profile);
    let out = assign(&params, &anchors, n_c, n_r, &[gt]).unwrap();

    let mut gt_rows = Array3::zeros((1, boxes.len(), 7));
    for (m, (b, _)) in boxes.iter().enumerate() {
        for (k, v) in b.to_array().into_iter().enumerate() {
            gt_rows[[0, m, k]] = v;
        }
    }
    let mask = foreground_mask(gt_rows.view(), &mask_params).unwrap();
    let xs = mask_params.cell_coordinates(0, n_x);
    let ys = mask_params.cell_coordinates(1, n_y);

    let mut positives_per_box = vec![0usize; boxes.len()];
    for a in 0..anchors.len() {
        if out.labels[[0, a]] <= 0.0 {
            continue;
        }
        let cell = a / (n_c * n_r);
        let (iy, ix) = (y0 + cell / 60, x0 + cell % 60);
        let anchor = &anchors[a];
        let m = out.gt_index[[0, a]] as usize;
        positives_per_box[m] += 1;
        let (planted_box, class) = boxes[m];
        assert_eq!(out.labels[[0, a]], class as f64);
        // The foreground mask of Eq. 4 puts this cell inside the box.
        assert_eq!(
            mask[[0, iy, ix]],
            1.0,
            "{profile}: positive anchor at cell ({iy}, {ix}) outside M_fg"
        );
        // The mask's cell position is the anchor (both profiles' rules agree).
        assert!(
            (xs[ix] - anchor.x).abs() <= 1e-12 && (ys[iy] - anchor.y).abs() <= 1e-12,
            "{profile}: mask cell ({iy}, {ix}) is not at the anchor"
        );
        // The voxel grid's cell centre: the same point (paper), within the drift (upstream).
        let (vx, vy) = voxel_cell_centre(&voxels, iy, ix);
        let drift = match profile {
            Profile::Paper => 1e-12,
            Profile::Upstream => 0.1 + 1e-9,
        };
        assert!(
            (vx - anchor.x).abs() <= drift && (vy - anchor.y).abs() <= drift,
            "{profile}: voxel centre ({vx}, {vy}) vs anchor ({}, {})",
            anchor.x,
            anchor.y
        );
        assert!(
            planted_box.contains_bev_point(vx, vy),
            "{profile}: the voxel centre of a positive cell is outside the box"
        );
        // Decoding the target gives the planted box.
        let mut t = [0.0; 7];
        for k in 0..7 {
            t[k] = out.box_targets[[0, a, k]];
        }
        let back = decode_one(&params.coder, &t, anchor);
        for (u, v) in back.to_array().iter().zip(planted_box.to_array()) {
            let scale = v.abs().max(1.0);
            let wrapped = (u - v)
                .abs()
                .min(((u - v).abs() - 2.0 * core::f64::consts::PI).abs());
            assert!(
                wrapped <= 1e-12 * scale,
                "{profile}: decode(target) {u} vs planted {v}"
            );
        }
        // Above the matched threshold, or a forced match.
        let iou = match_iou(params.matching, anchor, &planted_box);
        assert_eq!(iou, out.max_iou[[0, a]]);
        assert!(
            iou >= params.matched[class - 1] || out.forced[[0, a]] == 1.0,
            "{profile}: IoU {iou} below threshold and not forced"
        );
    }
    assert!(
        positives_per_box.iter().all(|&n| n > 0),
        "{profile}: {positives_per_box:?}"
    );
}

#[test]
fn planted_boxes_agree_across_anchors_assignment_voxel_grid_and_mask_paper() {
    check_profile(Profile::Paper);
}

#[test]
fn planted_boxes_agree_across_anchors_assignment_voxel_grid_and_mask_upstream() {
    check_profile(Profile::Upstream);
}
