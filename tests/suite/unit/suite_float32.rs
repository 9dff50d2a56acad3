//! Unit tests of `liga_ref::suite::float32` (src/suite/float32.rs).

use liga_ref::gradcheck::unravel;
use liga_ref::suite::float32::*;

#[test]
fn rounding_up_never_lowers_and_keeps_two_digits() {
    for v in [1.0, 1.01e-7, 9.99e-7, 3.3333e-12, 0.12345, 7.0e-300] {
        let r = round_up_2_digits(v);
        assert!(r >= v && r <= v * 1.1 + 1e-300, "{v} -> {r}");
        assert!(format!("{r:e}").len() <= 8, "{v} -> {r:e}");
    }
    assert_eq!(round_up_2_digits(0.0), 0.0);
    assert_eq!(round_up_2_digits(1.2e-6), 1.2e-6);
}

#[test]
fn ravel_inverts_unravel() {
    let shape = [2, 3, 4];
    for flat in 0..24 {
        assert_eq!(ravel(&unravel(flat, &shape), &shape), Some(flat));
    }
    assert_eq!(ravel(&[2, 0, 0], &shape), None);
    assert_eq!(ravel(&[0, 0], &shape), None);
}
