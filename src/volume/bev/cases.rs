//! Golden cases for the BEV reshape (`fixtures/bev.json`).

use crate::bev::op::{BevOp, TOLERANCE};
use crate::bev::BevParams;
use crate::cases::{build_fixture, case_rng, CaseSpec};
use crate::fixtures::FixtureFile;
use crate::profile::Profile;
use crate::tensor::{from_flat, TensorMap};
use crate::Result;

/// Every flag used in `bev.json`, defined once.
pub const NOTES: &[(&str, &str)] = &[
    ("paper_profile", "Paper profile: camera grid (n_z, n_y, n_x), vertical axis 3 (camera y), factor 4."),
    ("upstream_profile", "Upstream profile: LiDAR grid (n_z, n_y, n_x), vertical axis 2 (LiDAR z), factor 4."),
    ("default_params", "The profile's default vertical axis and factor."),
    ("remainder_dropped", "The vertical extent is not a multiple of the factor: the last rows are dropped (zero gradient), as AvgPool3d."),
    ("reshape_only", "Factor 1: a pure channel-major merge."),
    ("vertical_last", "Vertical axis 4."),
];

fn case(
    name: &'static str,
    comment: &str,
    flags: &[&'static str],
    group: &'static str,
    p: BevParams,
    shape: [usize; 5],
) -> CaseSpec {
    let mut rng = case_rng(name);
    let out = p.output_shape(&shape).expect("valid case shape");
    let len: usize = shape.iter().product();
    let out_len: usize = out.iter().product();
    let mut inputs = TensorMap::new();
    inputs.insert(
        "volume".into(),
        from_flat(&shape, rng.uniform_vec(len, -1.0, 1.0)).expect("shape"),
    );
    inputs.insert(
        "d_bev".into(),
        from_flat(&out, rng.uniform_vec(out_len, -1.0, 1.0)).expect("shape"),
    );
    CaseSpec {
        name,
        comment: comment.to_string(),
        flags: flags.to_vec(),
        group,
        profile: p.profile,
        params: serde_json::to_value(p).expect("params serialize"),
        inputs,
    }
}

/// Upstream: (N, C, n_z, n_y, n_x) pooled along n_z by 4.
pub fn upstream_pool_lidar_z() -> CaseSpec {
    case(
        "upstream_pool_lidar_z",
        "(1, 3, 8, 2, 3) pooled by 4 along axis 2: bev (1, 6, 2, 3), channel 2c + h'",
        &["upstream_profile", "default_params"],
        "upstream-default",
        BevParams::for_profile(Profile::Upstream),
        [1, 3, 8, 2, 3],
    )
}

/// Paper: (N, C, n_z, n_y, n_x) pooled along n_y by 4.
pub fn paper_pool_camera_y() -> CaseSpec {
    case(
        "paper_pool_camera_y",
        "(1, 2, 3, 8, 2) pooled by 4 along axis 3 (camera y): bev (1, 4, 3, 2) over (Z, X)",
        &["paper_profile", "default_params"],
        "paper-default",
        BevParams::for_profile(Profile::Paper),
        [1, 2, 3, 8, 2],
    )
}

/// Height 6 with factor 4.
pub fn remainder_rows_dropped() -> CaseSpec {
    case(
        "remainder_rows_dropped",
        "Vertical extent 6, factor 4: one pooled row; rows 4 and 5 are dropped",
        &["upstream_profile", "default_params", "remainder_dropped"],
        "upstream-default",
        BevParams::for_profile(Profile::Upstream),
        [2, 2, 6, 2, 2],
    )
}

/// Factor 1.
pub fn factor_one_is_a_reshape() -> CaseSpec {
    case(
        "factor_one_is_a_reshape",
        "Factor 1: bev is volume viewed as (N, C * H, R1, R2)",
        &["upstream_profile", "reshape_only"],
        "reshape",
        BevParams {
            profile: Profile::Upstream,
            vertical_axis: 2,
            factor: 1,
        },
        [1, 2, 3, 2, 2],
    )
}

/// Vertical axis 4, factor 2.
pub fn vertical_axis_last() -> CaseSpec {
    case(
        "vertical_axis_last",
        "Vertical axis 4 with factor 2 on (1, 2, 2, 3, 5): bev (1, 4, 2, 3), the last row dropped",
        &["paper_profile", "vertical_last", "remainder_dropped"],
        "vertical-last",
        BevParams {
            profile: Profile::Paper,
            vertical_axis: 4,
            factor: 2,
        },
        [1, 2, 2, 3, 5],
    )
}

/// Every case, in file order.
pub fn all_cases() -> Vec<CaseSpec> {
    vec![
        upstream_pool_lidar_z(),
        paper_pool_camera_y(),
        remainder_rows_dropped(),
        factor_one_is_a_reshape(),
        vertical_axis_last(),
    ]
}

/// `fixtures/bev.json`.
pub fn fixture() -> Result<FixtureFile> {
    build_fixture(&BevOp, NOTES, TOLERANCE, TOLERANCE, all_cases())
}
