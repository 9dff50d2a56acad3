//! Unit tests of `liga_ref::training::total_loss` (src/training/total_loss.rs).

use liga_ref::profile::Profile;
use liga_ref::training::total_loss::*;

#[test]
fn hand_computed_total_with_the_paper_weights() {
    // 1 + (2 + 0.5·4 + 1·8 + 0.2·10) + 1·(1 + 3) + 1·(0.5 + 0.25 + 0.125) = 1 + 14 + 4 + 0.875.
    let t = Terms::from_array([1.0, 2.0, 4.0, 8.0, 10.0, 1.0, 3.0, 0.5, 0.25, 0.125]);
    for profile in Profile::ALL {
        let r = forward(&TotalLossParams::for_profile(profile), &t).unwrap();
        assert_eq!(r.l, 19.875, "{profile}");
        assert_eq!(r.l_det, 14.0);
        assert_eq!(r.log[7], 8.0); // rpn_loss_iou is logged before its weight
    }
}
