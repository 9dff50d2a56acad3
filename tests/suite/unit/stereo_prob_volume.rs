//! Unit tests of `liga_ref::stereo::prob_volume` (src/stereo/prob_volume.rs).

use liga_ref::stereo::prob_volume::*;

#[test]
fn align_corners_taps_hit_both_ends() {
    let t = align_corners_taps(72, 288);
    assert_eq!((t[0].i0, t[0].w0, t[0].w1), (0, 1.0, 0.0));
    assert_eq!((t[287].i0, t[287].i1, t[287].w0), (71, 71, 1.0));
    let one = align_corners_taps(1, 4);
    assert!(one.iter().all(|t| t.i0 == 0 && t.i1 == 0 && t.w0 == 1.0));
    let single_out = align_corners_taps(5, 1);
    assert_eq!(single_out[0].i0, 0);
}

#[test]
fn softmax_is_shift_invariant_and_sums_to_one() {
    let x = vec![1.0, -2.0, 0.5, 700.0, 701.0, 699.0];
    let p = softmax_depth(&x, 1, 3, 2);
    for k in 0..2 {
        let s: f64 = (0..3).map(|w| p[w * 2 + k]).sum();
        assert!((s - 1.0).abs() < 1e-15);
    }
    assert!(p.iter().all(|v| v.is_finite()));
}
