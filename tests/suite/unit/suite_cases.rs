//! Unit tests of `liga_ref::suite::cases` (src/suite/cases.rs).

use liga_ref::suite::cases::*;

#[test]
fn fnv1a64_matches_its_published_test_values() {
    // From the FNV reference test suite: "" and "a".
    assert_eq!(fnv1a64(""), 0xcbf29ce484222325);
    assert_eq!(fnv1a64("a"), 0xaf63dc4c8601ec8c);
}
