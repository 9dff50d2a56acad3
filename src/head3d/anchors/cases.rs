//! Golden cases for the anchor set (`fixtures/anchors.json`).

use crate::anchors::op::{AnchorsOp, TOLERANCE};
use crate::anchors::{AnchorParams, AnchorPositions, UPSTREAM_ROTATION_90};
use crate::cases::{build_fixture, CaseSpec};
use crate::fixtures::FixtureFile;
use crate::profile::Profile;
use crate::tensor::TensorMap;
use crate::Result;

/// Every flag used in `anchors.json`, defined once.
pub const NOTES: &[(&str, &str)] = &[
    ("paper_profile", "Paper profile: anchors on the cell centres, rotations 0 and pi/2."),
    ("upstream_profile", "Upstream profile: corner-aligned anchors (stride extent/(n-1)), rotations 0 and the literal 1.57."),
    ("small_grid", "A small grid over a reduced range (the paper-size grid is too large for a fixture; run `liga-ref run anchors` for it)."),
    ("single_cell", "n = 1 along an axis: the cell centre (paper) or x_min itself (upstream)."),
    ("literal_1_57", "The second rotation is 1.57, not pi/2 (upstream)."),
];

fn case(
    name: &'static str,
    comment: &str,
    flags: &[&'static str],
    group: &'static str,
    p: AnchorParams,
) -> CaseSpec {
    let mut all = vec![match p.profile {
        Profile::Paper => "paper_profile",
        Profile::Upstream => "upstream_profile",
    }];
    all.extend_from_slice(flags);
    CaseSpec {
        name,
        comment: comment.to_string(),
        flags: all,
        group,
        profile: p.profile,
        params: serde_json::to_value(&p).expect("params"),
        inputs: TensorMap::new(),
    }
}

fn small(profile: Profile, grid: [usize; 2]) -> AnchorParams {
    let mut p = AnchorParams::for_profile(profile);
    p.range = [2.0, -3.0, -3.0, 5.6, 3.4, 1.0];
    p.grid = grid;
    p
}

/// Paper: 4 × 3 cells of 1.6 m × 1.2 m.
pub fn small_grid_paper() -> CaseSpec {
    case(
        "small_grid_paper",
        "A 4 x 3 grid (n_y x n_x) on the cell centres, three classes, rotations 0 and pi/2",
        &["small_grid"],
        "paper_small_grid",
        small(Profile::Paper, [4, 3]),
    )
}

/// Upstream: the same range and grid, corner-aligned.
pub fn small_grid_upstream() -> CaseSpec {
    case(
        "small_grid_upstream",
        "The same 4 x 3 grid corner-aligned: the first and last anchors sit on the range's edges",
        &["small_grid", "literal_1_57"],
        "upstream_small_grid",
        small(Profile::Upstream, [4, 3]),
    )
}

/// One cell along x: the centre (paper) and x_min (upstream).
pub fn single_cell_paper() -> CaseSpec {
    case(
        "single_cell_paper",
        "n_x = 1: the anchor sits on the cell centre x = (x_min + x_max)/2",
        &["small_grid", "single_cell"],
        "paper_single_cell",
        small(Profile::Paper, [2, 1]),
    )
}

/// One cell along x, upstream: `x_0 = x_min` (upstream divides by n − 1 = 0; arange then yields x_min).
pub fn single_cell_upstream() -> CaseSpec {
    case(
        "single_cell_upstream",
        "n_x = 1 corner-aligned: x_0 = x_min",
        &["small_grid", "single_cell", "literal_1_57"],
        "upstream_single_cell",
        small(Profile::Upstream, [2, 1]),
    )
}

/// The upstream rotations with cell-centre positions, for a reader comparing the two
/// choices separately.
pub fn cell_centres_with_1_57() -> CaseSpec {
    let mut p = small(Profile::Upstream, [2, 2]);
    p.positions = AnchorPositions::CellCentres;
    p.rotations = vec![0.0, UPSTREAM_ROTATION_90];
    case(
        "cell_centres_with_1_57",
        "Cell centres with upstream's rotations: only the rotation differs from the paper profile",
        &["small_grid", "literal_1_57"],
        "upstream_cell_centres",
        p,
    )
}

/// `fixtures/anchors.json`.
pub fn fixture() -> Result<FixtureFile> {
    build_fixture(
        &AnchorsOp,
        NOTES,
        TOLERANCE,
        TOLERANCE,
        vec![
            small_grid_paper(),
            small_grid_upstream(),
            single_cell_paper(),
            single_cell_upstream(),
            cell_centres_with_1_57(),
        ],
    )
}
