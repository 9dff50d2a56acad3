//! Unit tests of `liga_ref::head2d::assign` (src/head2d/assign.rs).

use liga_ref::head2d::assign::*;

#[test]
fn identical_ious_give_a_zero_std_and_their_own_mean() {
    // 0.1 summed three times is not 0.3 in f64: the rule pins m = 0.1 exactly.
    assert_eq!(mean_and_std(&[0.1, 0.1, 0.1], 1), (0.1, 0.0));
    assert!(mean_and_std(&[0.5], 1).1.is_nan());
    let (m, s) = mean_and_std(&[0.0, 1.0], 1);
    assert_eq!(m, 0.5);
    assert_eq!(s, libm::sqrt(0.5));
}

#[test]
fn distance_ties_go_to_the_lower_index() {
    let centres = [[0.0, 0.0], [2.0, 0.0], [4.0, 0.0], [6.0, 0.0]];
    // (3, 0) is 1 from anchors 1 and 2; 3 from 0 and 3.
    assert_eq!(nearest_k(&centres, 0..4, &[3.0, 0.0], 1), vec![1]);
    assert_eq!(nearest_k(&centres, 0..4, &[3.0, 0.0], 3), vec![1, 2, 0]);
}
