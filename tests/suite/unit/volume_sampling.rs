//! Unit tests of `liga_ref::volume::sampling` (src/volume/sampling.rs).

use liga_ref::volume::sampling::*;

#[test]
fn partial_values_within_one_node_outside() {
    assert_eq!(axis_taps(-0.25, 3), [None, Some((0, 0.75))]);
    assert_eq!(axis_taps(2.5, 3), [Some((2, 0.5)), None]);
    assert_eq!(axis_taps(3.0, 3), [None, None]);
    assert_eq!(axis_taps(-1.5, 3), [None, None]);
    assert_eq!(axis_taps(f64::NAN, 3), [None, None]);
    assert_eq!(axis_taps(f64::INFINITY, 3), [None, None]);
    assert_eq!(axis_taps(-1e300, 3), [None, None]);
}

#[test]
fn integer_positions_list_the_right_hand_tap_with_weight_zero() {
    assert_eq!(axis_taps(1.0, 3), [Some((1, 1.0)), Some((2, 0.0))]);
    assert_eq!(axis_taps(2.0, 3), [Some((2, 1.0)), None]);
    // x = −1: PyTorch lists node 0 with weight 0.
    assert_eq!(axis_taps(-1.0, 3), [None, Some((0, 0.0))]);
}

#[test]
fn trilinear_order_is_z_then_y_then_x() {
    let s = trilinear_stencil(0.5, 0.5, 0.5, (2, 2, 2));
    assert_eq!(s.offset, [0, 1, 2, 3, 4, 5, 6, 7]);
    assert!(s.weight.iter().all(|&w| w == 0.125));
}
