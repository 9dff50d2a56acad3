//! Unit tests of `liga_ref::common::domain` (src/common/domain.rs).

use liga_ref::common::domain::*;

#[test]
fn each_check_names_the_parameter_value_and_domain() {
    let e = weight("lambda_im", 1e308).unwrap_err().to_string();
    assert_eq!(
        e,
        "invalid parameter `lambda_im`: 1e308 is outside its domain [0.0, 1000000.0]"
    );
    assert!(finite("x", f64::NAN).is_err());
    assert!(finite("x", 1.0).is_ok());
    assert!(positive_at_most("s", 0.0, 1.0).is_err());
    assert!(positive_at_most("s", 1.0, 1.0).is_ok());
    assert!(closed("o", -1.0, 0.0, 1.0).is_err());
    assert!(closed("o", f64::NAN, 0.0, 1.0).is_err());
}
