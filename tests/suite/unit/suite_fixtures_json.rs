//! Unit tests of `liga_ref::suite::fixtures::json` (src/suite/fixtures/json.rs).

use liga_ref::suite::fixtures::json::*;
use serde_json::json;
use serde_json::Value;

#[test]
fn layout_is_stable_and_parses_back_to_the_same_value() {
    let v = json!({
        "b": 1,
        "a": {"shape": [2, 3], "data": [0.1, -2.5e-300, 1e21, 3.0, 5.0, 6.0]},
        "cases": [{"id": 1}, {"id": 2}],
        "empty": [],
        "none": {}
    });
    let text = render(&v);
    assert_eq!(text, render(&v));
    assert!(text.starts_with("{\n  \"b\": 1,\n  \"a\": {"), "{text}");
    let back: Value = serde_json::from_str(&text).unwrap();
    assert_eq!(back, v);
}

#[test]
fn long_scalar_arrays_wrap_within_the_width() {
    let data: Vec<f64> = (0..200).map(|i| i as f64 * 0.123456789).collect();
    let v = json!({"data": data});
    let text = render(&v);
    for line in text.lines() {
        assert!(line.len() <= LINE_WIDTH, "{line}");
    }
    let back: Value = serde_json::from_str(&text).unwrap();
    assert_eq!(back, v);
}
