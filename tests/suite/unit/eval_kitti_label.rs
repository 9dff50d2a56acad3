//! Unit tests of `liga_ref::eval::kitti_label` (src/eval/kitti_label.rs).

use liga_ref::eval::kitti_label::*;
use std::path::Path;

const CAR: &str =
    "Car 0.00 0 -1.58 587.01 173.33 614.12 200.12 1.65 1.67 3.64 -0.65 1.71 46.70 -1.59";

#[test]
fn parses_and_round_trips() {
    let o = parse_line(CAR).unwrap();
    assert_eq!(o.name, "Car");
    assert_eq!(o.label.l, 3.64);
    assert_eq!(o.score, None);
    let back = parse_line(&format_line(&o)).unwrap();
    assert_eq!(back, o);
    let d = parse_line(&format!("{CAR} 0.93")).unwrap();
    assert_eq!(d.score, Some(0.93));
    assert_eq!(parse_line(&format_line(&d)).unwrap(), d);
}

#[test]
fn errors_name_line_and_field() {
    let p = Path::new("000007.txt");
    let text = format!("{CAR}\nCar 0 0 0 1 2 3\n");
    let e = parse_label_text(p, &text).unwrap_err().to_string();
    assert!(
        e.contains("000007.txt") && e.contains("line 2") && e.contains("got 7"),
        "{e}"
    );
    let e = parse_label_text(p, &CAR.replace("1.65", "nan"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("line 1") && e.contains("field 9 (h)"), "{e}");
    let e = parse_label_text(p, &CAR.replace("1.65", "-1.65"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("must be > 0"), "{e}");
    let e = parse_label_text(p, &format!("{CAR}\n\n"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("line 2"), "{e}");
    let e = parse_label_text(p, &format!("{CAR}\n{CAR} 0.5\n"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("line 2") && e.contains("line 1 has 15"), "{e}");
    let e = parse_line(&CAR.replace(" 0 -1.58", " 0.5 -1.58")).unwrap_err();
    assert!(e.contains("occluded"), "{e}");
}

#[test]
fn dont_care_keeps_placeholder_sizes() {
    let dc = "DontCare -1 -1 -10 503.89 169.71 590.61 190.13 -1 -1 -1 -1000 -1000 -1000 -10";
    let o = parse_line(dc).unwrap();
    assert_eq!(o.name, DONT_CARE);
    assert_eq!(o.label.h, -1.0);
}
