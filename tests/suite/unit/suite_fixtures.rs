//! Unit tests of `liga_ref::suite::fixtures` (src/suite/fixtures/mod.rs).

use liga_ref::suite::fixtures::*;
use liga_ref::Error;

#[test]
fn non_finite_values_round_trip_as_tagged_strings() {
    let t = TensorJson {
        shape: vec![5],
        data: vec![
            JsonF64(1.5),
            JsonF64(f64::NAN),
            JsonF64(f64::INFINITY),
            JsonF64(f64::NEG_INFINITY),
            JsonF64(-0.0),
        ],
    };
    let text = serde_json::to_string(&t).unwrap();
    assert_eq!(
        text,
        r#"{"shape":[5],"data":[1.5,"NaN","Infinity","-Infinity",-0.0]}"#
    );
    let back: TensorJson = serde_json::from_str(&text).unwrap();
    assert_eq!(back.data[0].0, 1.5);
    assert!(back.data[1].0.is_nan());
    assert_eq!(back.data[2].0, f64::INFINITY);
    assert_eq!(back.data[3].0, f64::NEG_INFINITY);
    assert!(back.data[4].0 == 0.0 && back.data[4].0.is_sign_negative());
    assert!(serde_json::from_str::<TensorJson>(r#"{"shape":[1],"data":["nan"]}"#).is_err());
}

#[test]
fn f64_round_trips_exactly_through_the_layout() {
    let mut rng = liga_ref::rng::SeededRng::new(3);
    let values: Vec<f64> = (0..2000)
        .map(|i| {
            let bits = rng.next_u64();
            let v = f64::from_bits(bits);
            if v.is_finite() {
                v
            } else {
                i as f64 * 1e-310
            }
        })
        .collect();
    let t = TensorJson {
        shape: vec![values.len()],
        data: values.iter().map(|&v| JsonF64(v)).collect(),
    };
    let text = json::render(&serde_json::to_value(&t).unwrap());
    let back: TensorJson = serde_json::from_str(&text).unwrap();
    for (a, b) in values.iter().zip(&back.data) {
        assert_eq!(a.to_bits(), b.0.to_bits());
    }
}

#[test]
fn shape_and_length_must_agree() {
    let t = TensorJson {
        shape: vec![2, 2],
        data: vec![JsonF64(1.0); 3],
    };
    assert!(matches!(t.to_array("x"), Err(Error::Shape { .. })));
}
