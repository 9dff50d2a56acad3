//! Unit tests of `liga_ref::volume::sample_index` (src/volume/sample_index.rs).

use liga_ref::volume::sample_index::*;
use liga_ref::voxel_grid::Projected;

#[test]
fn align_corners_maps_the_range_ends_onto_the_first_and_last_node() {
    let r = AxisRule::AlignCorners {
        lo: 0.0,
        hi: 1247.0,
    };
    assert_eq!(r.index(0.0, 312), 0.0);
    assert_eq!(r.index(1247.0, 312), 311.0);
    assert_eq!(r.index(1247.0, 1248), 1247.0);
    let d = DepthRule::AlignCorners { lo: 2.0, hi: 59.6 };
    assert_eq!(d.index(2.0, 72), 0.0);
    assert_eq!(d.index(59.6, 72), 71.0);
}

#[test]
fn upstream_validity_is_closed_at_both_ends() {
    let v = Validity::Upstream {
        width: 1242.0,
        height: 320.0,
        z_lo: 2.0,
        z_hi: 59.6,
    };
    let q = |u, v_, z| Projected {
        u,
        v: v_,
        depth: z,
        h2: z,
    };
    assert!(v.accepts(&q(1242.0, 320.0, 59.6)));
    assert!(v.accepts(&q(0.0, 0.0, 2.0)));
    assert!(!v.accepts(&q(1242.0 + 1e-9, 10.0, 10.0)));
    assert!(!v.accepts(&q(-1e-12, 10.0, 10.0)));
    assert!(!v.accepts(&q(5.0, 5.0, 1.999_999_999)));
}
