//! Conformance tests for Eq. 2 (`spec/voxel_resample.md`): the resampling into the 3D
//! volume, the probability volume it samples, and the BEV reshape after it.
//!
//! Gradient and adjoint checks, the properties the spec promises (linear functions are
//! reproduced, nodes return stored values), the claims the golden cases make, and the
//! errors bad input gets.

use liga_ref::bev::{self, BevParams};
use liga_ref::depth_bins::DepthBins;
use liga_ref::gradcheck::{
    check_adjoint, check_gradient, dot, jvp_by_central_difference, Blocks, FiniteDifference,
    Tolerance,
};
use liga_ref::prob_volume::{self, ProbVolumeParams};
use liga_ref::profile::Profile;
use liga_ref::registry::{self};
use liga_ref::rng::SeededRng;
use liga_ref::sampling::{bilinear_stencil, trilinear_stencil};
use liga_ref::tensor::TensorMap;
use liga_ref::voxel_grid::{project_grid, Frame, VoxelGrid};
use liga_ref::voxel_resample::cases as vr_cases;
use liga_ref::voxel_resample::op::cropped_p2;
use liga_ref::voxel_resample::{
    backward, forward, forward_backward, pixel_indices, projection_matrix, volume_indices,
    AxisRule, DepthRule, PixelIndex, Validity, VolumeIndex, VoxelResampleParams,
};
use liga_ref::Error;
use ndarray::{Array3, Array4, Array5, ArrayD, Ix4, Ix5};
use proptest::prelude::*;

/// Minimum distance of every sample index from an integer in the gradient checks.
const AWAY_FROM_INTEGERS: f64 = 1e-6;

fn random(rng: &mut SeededRng, shape: &[usize], lo: f64, hi: f64) -> ArrayD<f64> {
    let len = shape.iter().product();
    ArrayD::from_shape_vec(shape, rng.uniform_vec(len, lo, hi)).unwrap()
}

struct Setup {
    params: VoxelResampleParams,
    v_st: Array5<f64>,
    f_sem: Array4<f64>,
    p_st: Array4<f64>,
    proj: Array3<f64>,
}

fn paper_setup(seed: u64) -> Setup {
    let unit = AxisRule::Affine {
        origin: 0.0,
        step: 1.0,
    };
    let params = VoxelResampleParams {
        profile: Profile::Paper,
        // Origin jittered so that no sample index is an integer.
        grid: VoxelGrid {
            frame: Frame::Camera,
            origin: [-1.513, -0.4871, 1.3037],
            voxel_size: [0.5, 0.5, 0.75],
            shape: [5, 2, 5],
        },
        stereo: VolumeIndex {
            u: unit,
            v: unit,
            depth: DepthRule::Bins {
                levels: DepthBins {
                    z_min: 2.0,
                    v_d: 1.0,
                    count: 3,
                    offset: 0.0,
                },
            },
        },
        semantic: PixelIndex { u: unit, v: unit },
        probability: VolumeIndex {
            u: AxisRule::Affine {
                origin: 0.0,
                step: 0.5,
            },
            v: AxisRule::Affine {
                origin: 0.0,
                step: 0.5,
            },
            depth: DepthRule::Bins {
                levels: DepthBins {
                    z_min: 2.0,
                    v_d: 0.5,
                    count: 6,
                    offset: 0.5,
                },
            },
        },
        validity: Validity::All,
    };
    let mut rng = SeededRng::new(seed);
    let k = [
        [2.0, 0.0, 2.9, 0.5],
        [0.0, 2.0, 1.1, 0.06],
        [0.0, 0.0, 1.0, 0.005],
    ];
    Setup {
        params,
        v_st: random(&mut rng, &[1, 2, 3, 3, 6], -1.0, 1.0)
            .into_dimensionality()
            .unwrap(),
        f_sem: random(&mut rng, &[1, 3, 3, 6], -1.0, 1.0)
            .into_dimensionality()
            .unwrap(),
        p_st: random(&mut rng, &[1, 6, 6, 12], 0.0, 1.0)
            .into_dimensionality()
            .unwrap(),
        proj: Array3::from_shape_fn((1, 3, 4), |(_, r, c)| k[r][c]),
    }
}

fn upstream_setup(seed: u64) -> Setup {
    let u = AxisRule::AlignCorners { lo: 0.0, hi: 23.0 };
    let v = AxisRule::AlignCorners { lo: 0.0, hi: 7.0 };
    let depth = DepthRule::AlignCorners { lo: 2.0, hi: 6.0 };
    let params = VoxelResampleParams {
        profile: Profile::Upstream,
        grid: VoxelGrid {
            frame: Frame::Lidar,
            origin: [1.9013, -2.0117, -0.9031],
            voxel_size: [0.9, 0.8, 0.9],
            shape: [6, 5, 2],
        },
        stereo: VolumeIndex { u, v, depth },
        semantic: PixelIndex { u, v },
        probability: VolumeIndex { u, v, depth },
        validity: Validity::Upstream {
            width: 22.0,
            height: 8.0,
            z_lo: 2.0,
            z_hi: 6.0,
        },
    };
    let mut rng = SeededRng::new(seed);
    let p = [
        [6.0, 0.0, 11.7, 0.3],
        [0.0, 6.0, 3.9, 0.01],
        [0.0, 0.0, 1.0, 0.002],
    ];
    let q = [
        [5.0, 0.0, 12.3, -0.2],
        [0.0, 5.5, 3.3, 0.0],
        [0.0, 0.0, 1.0, 0.0],
    ];
    Setup {
        params,
        v_st: random(&mut rng, &[2, 2, 4, 2, 6], -1.0, 1.0)
            .into_dimensionality()
            .unwrap(),
        f_sem: random(&mut rng, &[2, 2, 2, 6], -1.0, 1.0)
            .into_dimensionality()
            .unwrap(),
        p_st: random(&mut rng, &[2, 5, 8, 24], 0.0, 1.0)
            .into_dimensionality()
            .unwrap(),
        proj: Array3::from_shape_fn(
            (2, 3, 4),
            |(n, r, c)| if n == 0 { p[r][c] } else { q[r][c] },
        ),
    }
}

/// Every sample index of every voxel of `s` (for the sampled tensors), for checking
/// the distance to integers.
fn all_indices(s: &Setup) -> Vec<f64> {
    let (_, _, d_st, h_st, w_st) = s.v_st.dim();
    let (_, _, h_sem, w_sem) = s.f_sem.dim();
    let (_, d_p, h_p, w_p) = s.p_st.dim();
    let mut out = Vec::new();
    for n in 0..s.proj.dim().0 {
        for q in project_grid(
            &s.params.grid,
            &projection_matrix(&s.proj.view(), n),
            "projection",
        )
        .unwrap()
        {
            out.extend(volume_indices(&s.params.stereo, &q, (d_st, h_st, w_st)));
            out.extend(pixel_indices(&s.params.semantic, &q, (h_sem, w_sem)));
            out.extend(volume_indices(&s.params.probability, &q, (d_p, h_p, w_p)));
        }
    }
    out
}

fn pack(s: &Setup) -> Vec<f64> {
    s.v_st
        .iter()
        .chain(s.f_sem.iter())
        .chain(s.p_st.iter())
        .copied()
        .collect()
}

fn unpack(s: &Setup, x: &[f64]) -> (Array5<f64>, Array4<f64>, Array4<f64>) {
    let (a, b) = (s.v_st.len(), s.f_sem.len());
    (
        Array5::from_shape_vec(s.v_st.raw_dim(), x[..a].to_vec()).unwrap(),
        Array4::from_shape_vec(s.f_sem.raw_dim(), x[a..a + b].to_vec()).unwrap(),
        Array4::from_shape_vec(s.p_st.raw_dim(), x[a + b..].to_vec()).unwrap(),
    )
}

fn run_forward(s: &Setup, x: &[f64]) -> Vec<f64> {
    let (v, f, p) = unpack(s, x);
    forward(v.view(), f.view(), p.view(), s.proj.view(), &s.params)
        .unwrap()
        .volume_3d
        .iter()
        .copied()
        .collect()
}

fn grads_flat(s: &Setup, g: &Array5<f64>) -> Vec<f64> {
    let d = backward(
        s.v_st.view(),
        s.f_sem.view(),
        s.p_st.view(),
        s.proj.view(),
        &s.params,
        g.view(),
    )
    .unwrap();
    d.d_stereo_volume
        .iter()
        .chain(d.d_semantic_feature.iter())
        .chain(d.d_depth_probability.iter())
        .copied()
        .collect()
}

fn blocks(s: &Setup) -> Blocks {
    Blocks::new(&[
        ("stereo_volume", s.v_st.shape()),
        ("semantic_feature", s.f_sem.shape()),
        ("depth_probability", s.p_st.shape()),
    ])
}

#[test]
fn backward_matches_central_differences() {
    for (label, s) in [("paper", paper_setup(1)), ("upstream", upstream_setup(2))] {
        let worst = all_indices(&s)
            .iter()
            .map(|x| (x - x.round()).abs())
            .fold(f64::INFINITY, f64::min);
        assert!(
            worst >= AWAY_FROM_INTEGERS,
            "{label}: a sample index is {worst:e} from an integer"
        );
        let out = forward(
            s.v_st.view(),
            s.f_sem.view(),
            s.p_st.view(),
            s.proj.view(),
            &s.params,
        )
        .unwrap();
        // Both halves must be exercised (non-zero somewhere), and some voxels invalid upstream.
        assert!(out.volume_3d.iter().any(|&v| v != 0.0));
        if label == "upstream" {
            assert!(out.valid.iter().any(|&v| v == 0.0) && out.valid.iter().any(|&v| v == 1.0));
        }
        let mut rng = SeededRng::new(3);
        let g = random(&mut rng, out.volume_3d.shape(), -1.0, 1.0)
            .into_dimensionality::<Ix5>()
            .unwrap();
        let gf: Vec<f64> = g.iter().copied().collect();
        let x = pack(&s);
        let analytic = grads_flat(&s, &g);
        check_gradient(
            label,
            |p| dot(&run_forward(&s, p), &gf),
            &x,
            &analytic,
            &blocks(&s),
            &FiniteDifference::default(),
        )
        .unwrap();
    }
}

#[test]
fn backward_is_the_adjoint_of_forward() {
    for (label, s) in [("paper", paper_setup(4)), ("upstream", upstream_setup(5))] {
        let x = pack(&s);
        let mut rng = SeededRng::new(6);
        let u = rng.uniform_vec(x.len(), -1.0, 1.0);
        let j_u = jvp_by_central_difference(|p| run_forward(&s, p), &x, &u, 1e-6);
        let out_shape = forward(
            s.v_st.view(),
            s.f_sem.view(),
            s.p_st.view(),
            s.proj.view(),
            &s.params,
        )
        .unwrap()
        .volume_3d
        .raw_dim();
        let v = Array5::from_shape_vec(out_shape, rng.uniform_vec(j_u.len(), -1.0, 1.0)).unwrap();
        let jt_v = grads_flat(&s, &v);
        let vf: Vec<f64> = v.iter().copied().collect();
        check_adjoint(label, &j_u, &vf, &u, &jt_v, Tolerance::new(1e-9, 1e-8)).unwrap();
    }
}

#[test]
fn stereo_half_is_linear_so_its_adjoint_is_exact_to_rounding() {
    let s = upstream_setup(7);
    let mut rng = SeededRng::new(8);
    let u: Array5<f64> = random(&mut rng, s.v_st.shape(), -1.0, 1.0)
        .into_dimensionality()
        .unwrap();
    let out = forward(
        u.view(),
        s.f_sem.view(),
        s.p_st.view(),
        s.proj.view(),
        &s.params,
    )
    .unwrap()
    .volume_3d;
    let c_st = s.v_st.dim().1;
    let v: Array5<f64> = random(&mut rng, out.shape(), -1.0, 1.0)
        .into_dimensionality()
        .unwrap();
    let mut v_st_only = v.clone();
    v_st_only
        .slice_mut(ndarray::s![.., c_st.., .., .., ..])
        .fill(0.0);
    let d = backward(
        u.view(),
        s.f_sem.view(),
        s.p_st.view(),
        s.proj.view(),
        &s.params,
        v_st_only.view(),
    )
    .unwrap();
    let j_u: Vec<f64> = out
        .slice(ndarray::s![.., ..c_st, .., .., ..])
        .iter()
        .copied()
        .collect();
    let vs: Vec<f64> = v
        .slice(ndarray::s![.., ..c_st, .., .., ..])
        .iter()
        .copied()
        .collect();
    let uf: Vec<f64> = u.iter().copied().collect();
    let jt: Vec<f64> = d.d_stereo_volume.iter().copied().collect();
    check_adjoint(
        "stereo half",
        &j_u,
        &vs,
        &uf,
        &jt,
        Tolerance::new(1e-13, 1e-13),
    )
    .unwrap();
}

#[test]
fn invalid_voxels_are_zero_and_get_no_gradient() {
    let s = upstream_setup(9);
    let out = forward(
        s.v_st.view(),
        s.f_sem.view(),
        s.p_st.view(),
        s.proj.view(),
        &s.params,
    )
    .unwrap();
    let (n, c, n_z, n_y, n_x) = out.volume_3d.dim();
    // A cotangent that is non-zero only on invalid voxels gives zero gradients.
    let mut g = Array5::zeros((n, c, n_z, n_y, n_x));
    for ((b, ch, k, j, i), val) in out.volume_3d.indexed_iter() {
        if out.valid[[b, k, j, i]] == 0.0 {
            assert_eq!(val.to_bits(), 0.0f64.to_bits(), "invalid voxel must be +0");
            g[[b, ch, k, j, i]] = 1.0;
        }
    }
    let d = backward(
        s.v_st.view(),
        s.f_sem.view(),
        s.p_st.view(),
        s.proj.view(),
        &s.params,
        g.view(),
    )
    .unwrap();
    assert!(d
        .d_stereo_volume
        .iter()
        .chain(d.d_semantic_feature.iter())
        .chain(d.d_depth_probability.iter())
        .all(|&x| x == 0.0));
}

/// Runs one golden case through the registry.
fn run_case(case: liga_ref::cases::CaseSpec) -> TensorMap {
    registry::by_name("voxel-resample")
        .unwrap()
        .run(&case.params, &case.inputs, case.name)
        .unwrap()
}

#[test]
fn upstream_limits_case_is_valid_exactly_on_the_closed_ends() {
    let case = vr_cases::upstream_exactly_on_validity_limits();
    let out = run_case(case);
    let projected = &out["projected"];
    let valid = &out["valid"];
    let (mut on_u, mut on_v, mut on_z_lo, mut on_z_hi, mut beyond_z) = (0, 0, 0, 0, 0);
    for k in 0..2 {
        for j in 0..11 {
            for i in 0..4 {
                let (u, v, z) = (
                    projected[[0, k, j, i, 0]],
                    projected[[0, k, j, i, 1]],
                    projected[[0, k, j, i, 2]],
                );
                let ok = valid[[0, k, j, i]] == 1.0;
                let inside = (0.0..=16.0).contains(&u)
                    && (0.0..=8.0).contains(&v)
                    && (2.0..=4.0).contains(&z);
                assert_eq!(
                    ok, inside,
                    "voxel ({i}, {j}, {k}) at (u, v, z) = ({u}, {v}, {z})"
                );
                on_u += (ok && (u == 16.0 || u == 0.0)) as usize;
                on_v += (ok && v == 8.0) as usize;
                on_z_lo += (ok && z == 2.0) as usize;
                on_z_hi += (ok && z == 4.0) as usize;
                beyond_z += (z == 5.0 && !ok) as usize;
            }
        }
    }
    assert!(
        on_u > 0 && on_v > 0 && on_z_lo > 0 && on_z_hi > 0 && beyond_z > 0,
        "{on_u} {on_v} {on_z_lo} {on_z_hi} {beyond_z}"
    );
}

#[test]
fn nodes_case_returns_stored_values_at_depth_two() {
    let case = vr_cases::paper_samples_on_nodes_first_and_last_level();
    let v_st = case.inputs["stereo_volume"].clone();
    let f_sem = case.inputs["semantic_feature"].clone();
    let p_st = case.inputs["depth_probability"].clone();
    let out = run_case(case);
    let vol = &out["volume_3d"];
    // k = 0 is z = 2: u = 2x + 4 ∈ {1, 3, 5, 7}, v = 2y + 2 ∈ {1, 3}, depth index 0.
    for j in 0..2 {
        for i in 0..4 {
            let (u, v) = (1 + 2 * i, 1 + 2 * j);
            for c in 0..2 {
                assert_eq!(vol[[0, c, 0, j, i]], v_st[[0, c, 0, v, u]]);
            }
            assert_eq!(
                vol[[0, 2, 0, j, i]],
                f_sem[[0, 0, v, u]] * p_st[[0, 0, 2 * v, 2 * u]]
            );
        }
    }
}

/// The worked example of `spec/voxel_resample.md`: upstream reads the 72-level volume
/// at a depth about half a bin beyond the voxel near z_min, and short of it near z_max.
#[test]
fn upstream_half_bin_offset_worked_example() {
    let rule = DepthRule::AlignCorners { lo: 2.0, hi: 59.6 };
    let centres = DepthBins::cost_volume_default(Profile::Upstream); // (w + 0.5) 0.8 + 2
    let read = |z: f64| {
        let i = rule.index(z, 72);
        (i + centres.offset) * centres.v_d + centres.z_min
    };
    assert!(
        (read(2.1) - 2.1 - 0.398_611).abs() < 1e-6,
        "{}",
        read(2.1) - 2.1
    );
    assert!((read(30.8) - 30.8).abs() < 1e-12);
    assert!(
        (read(59.5) - 59.5 + 0.398_611).abs() < 1e-6,
        "{}",
        read(59.5) - 59.5
    );
    // The same rule on the 288-level P_st: about half of a 0.2 m bin.
    let fine = DepthBins {
        z_min: 2.0,
        v_d: 0.2,
        count: 288,
        offset: 0.5,
    };
    let read_fine = |z: f64| (rule.index(z, 288) + fine.offset) * fine.v_d + fine.z_min;
    assert!(
        (read_fine(2.1) - 2.1 - 0.099_653).abs() < 1e-6,
        "{}",
        read_fine(2.1) - 2.1
    );
}

#[test]
fn default_profiles_see_the_same_point_at_the_same_place() {
    // A LiDAR point and its camera image: the paper's K_F pixels are the upstream
    // image pixels divided by 4.
    let up = VoxelResampleParams::for_profile(Profile::Upstream);
    let pa = VoxelResampleParams::for_profile(Profile::Paper);
    let p2 = cropped_p2(55.0);
    let k_f = liga_ref::voxel_resample::op::feature_projection(55.0, 4.0);
    let lidar = VoxelGrid {
        shape: [1, 1, 1],
        origin: [20.0, -1.3, -0.4],
        ..up.grid
    };
    let camera = VoxelGrid {
        frame: Frame::Camera,
        shape: [1, 1, 1],
        origin: [1.1, 0.2, 20.0],
        ..pa.grid
    };
    let m = |p: [[f64; 4]; 3]| nalgebra::Matrix3x4::from_fn(|r, c| p[r][c]);
    let a = project_grid(&lidar, &m(p2), "p2").unwrap()[0];
    let b = project_grid(&camera, &m(k_f), "k_f").unwrap()[0];
    assert!(
        (a.u / 4.0 - b.u).abs() < 1e-12 && (a.v / 4.0 - b.v).abs() < 1e-12 && a.depth == b.depth
    );
}

fn linear_volume(shape: (usize, usize, usize), coef: [f64; 4]) -> Vec<f64> {
    let (d, h, w) = shape;
    let mut out = Vec::with_capacity(d * h * w);
    for z in 0..d {
        for y in 0..h {
            for x in 0..w {
                out.push(coef[0] + coef[1] * x as f64 + coef[2] * y as f64 + coef[3] * z as f64);
            }
        }
    }
    out
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 128, .. ProptestConfig::default() })]

    /// Trilinear and bilinear interpolation reproduce a linear function of the index at
    /// every interior point.
    #[test]
    fn linear_function_of_the_index_is_reproduced_inside(
        d in 2usize..5, h in 2usize..5, w in 2usize..6,
        fx in 0.0f64..1.0, fy in 0.0f64..1.0, fz in 0.0f64..1.0,
        coef in proptest::array::uniform4(-3.0f64..3.0),
    ) {
        let data = linear_volume((d, h, w), coef);
        let (x, y, z) = (fx * (w - 1) as f64, fy * (h - 1) as f64, fz * (d - 1) as f64);
        let got = trilinear_stencil(x, y, z, (d, h, w)).read(&data);
        let want = coef[0] + coef[1] * x + coef[2] * y + coef[3] * z;
        prop_assert!((got - want).abs() <= 1e-12 * (1.0 + want.abs()), "{} vs {}", got, want);
        let plane = &data[..h * w];
        let got2 = bilinear_stencil(x, y, (h, w)).read(plane);
        let want2 = coef[0] + coef[1] * x + coef[2] * y;
        prop_assert!((got2 - want2).abs() <= 1e-12 * (1.0 + want2.abs()));
    }

    /// Sampling exactly at a node returns the stored value, bit for bit.
    #[test]
    fn nodes_return_stored_values(d in 1usize..5, h in 1usize..5, w in 1usize..6, seed in 0u64..1000) {
        let mut rng = SeededRng::new(seed);
        let data = rng.uniform_vec(d * h * w, -1.0, 1.0);
        for z in 0..d {
            for y in 0..h {
                for x in 0..w {
                    let s = trilinear_stencil(x as f64, y as f64, z as f64, (d, h, w));
                    prop_assert_eq!(s.read(&data).to_bits(), data[(z * h + y) * w + x].to_bits());
                }
            }
        }
        for y in 0..h {
            for x in 0..w {
                prop_assert_eq!(bilinear_stencil(x as f64, y as f64, (h, w)).read(&data).to_bits(), data[y * w + x].to_bits());
            }
        }
    }

    /// Through the whole op: a stereo volume filled with a linear function of its
    /// index gives, at every voxel whose sample is interior, that function of the
    /// voxel's continuous index.
    #[test]
    fn op_reproduces_a_linear_stereo_volume(seed in 0u64..500, coef in proptest::array::uniform4(-2.0f64..2.0)) {
        let mut s = paper_setup(seed);
        let (n, c, d, h, w) = s.v_st.dim();
        let lin = linear_volume((d, h, w), coef);
        s.v_st = Array5::from_shape_fn((n, c, d, h, w), |(_, _, z, y, x)| lin[(z * h + y) * w + x]);
        let out = forward(s.v_st.view(), s.f_sem.view(), s.p_st.view(), s.proj.view(), &s.params).unwrap();
        let points = project_grid(&s.params.grid, &projection_matrix(&s.proj.view(), 0), "p").unwrap();
        let (n_z, n_y, n_x) = s.params.grid.layout_dims();
        let mut interior = 0;
        for k in 0..n_z { for j in 0..n_y { for i in 0..n_x {
            let [x, y, z] = volume_indices(&s.params.stereo, &points[(k * n_y + j) * n_x + i], (d, h, w));
            if x >= 0.0 && x <= (w - 1) as f64 && y >= 0.0 && y <= (h - 1) as f64 && z >= 0.0 && z <= (d - 1) as f64 {
                interior += 1;
                let want = coef[0] + coef[1] * x + coef[2] * y + coef[3] * z;
                let got = out.volume_3d[[0, 1, k, j, i]];
                prop_assert!((got - want).abs() <= 1e-12 * (1.0 + want.abs()), "{} vs {}", got, want);
            }
        }}}
        prop_assert!(interior > 0);
    }
}

#[test]
fn bad_inputs_get_named_errors() {
    let s = paper_setup(11);
    let call = |v: &Array5<f64>,
                f: &Array4<f64>,
                p: &Array4<f64>,
                q: &Array3<f64>,
                params: &VoxelResampleParams| {
        forward(v.view(), f.view(), p.view(), q.view(), params)
    };
    let named = |r: Result<_, Error>, what: &str| {
        let e = r.expect_err("must fail");
        assert!(e.to_string().contains(what), "{e} should name {what}");
    };
    // Depth-bin count disagreeing with the tensor.
    let p_short = s.p_st.slice(ndarray::s![.., ..5, .., ..]).to_owned();
    named(
        call(&s.v_st, &s.f_sem, &p_short, &s.proj, &s.params),
        "probability.depth.levels.count",
    );
    // Batch mismatch.
    let f2 = ndarray::concatenate(ndarray::Axis(0), &[s.f_sem.view(), s.f_sem.view()]).unwrap();
    named(
        call(&s.v_st, &f2, &s.p_st, &s.proj, &s.params),
        "semantic_feature",
    );
    // NaN located.
    let mut v_nan = s.v_st.clone();
    v_nan[[0, 1, 2, 0, 3]] = f64::NAN;
    named(
        call(&v_nan, &s.f_sem, &s.p_st, &s.proj, &s.params),
        "stereo_volume",
    );
    // Projection shape and values.
    let q_bad = Array3::zeros((1, 3, 3));
    named(
        call(&s.v_st, &s.f_sem, &s.p_st, &q_bad, &s.params),
        "projection",
    );
    let mut q_behind = s.proj.clone();
    q_behind[[0, 2, 2]] = -1.0;
    named(
        call(&s.v_st, &s.f_sem, &s.p_st, &q_behind, &s.params),
        "projection[0]",
    );
    // Parameters.
    let mut p = s.params;
    p.semantic.u = AxisRule::Affine {
        origin: 0.0,
        step: 0.0,
    };
    named(
        call(&s.v_st, &s.f_sem, &s.p_st, &s.proj, &p),
        "semantic.u.step",
    );
    let mut p = s.params;
    p.stereo.v = AxisRule::AlignCorners { lo: 3.0, hi: 3.0 };
    named(call(&s.v_st, &s.f_sem, &s.p_st, &s.proj, &p), "stereo.v");
    let mut p = s.params;
    p.grid.shape[1] = 0;
    named(
        call(&s.v_st, &s.f_sem, &s.p_st, &s.proj, &p),
        "grid.shape[1]",
    );
    // Cotangent shape.
    let g = Array5::zeros((1, 5, 1, 1, 1));
    let e = backward(
        s.v_st.view(),
        s.f_sem.view(),
        s.p_st.view(),
        s.proj.view(),
        &s.params,
        g.view(),
    )
    .unwrap_err();
    assert!(e.to_string().contains("d_volume_3d"), "{e}");
    // Unknown JSON fields are rejected by the registry.
    let op = registry::by_name("voxel-resample").unwrap();
    let mut params = op.default_params(Profile::Paper);
    params["validity"] = serde_json::json!("everything");
    let case = vr_cases::paper_samples_on_nodes_first_and_last_level();
    // A parameter error names the parameter by its path in the JSON, not the inputs.
    assert!(matches!(
        op.run(&params, &case.inputs, "test"),
        Err(Error::Param { ref name, .. }) if name == "validity"
    ));
    // An unknown field is an error about the parameters as a whole (the CLI adds the file).
    let mut params = op.default_params(Profile::Paper);
    params["grid"]["no_such_field"] = serde_json::json!(1);
    match op.run(&params, &case.inputs, "test") {
        Err(Error::Param { name, reason }) => {
            assert_eq!(name, "parameters");
            assert!(reason.contains("no_such_field"), "{reason}");
        }
        other => panic!("{other:?}"),
    }
}

// ---- Probability volume ----------------------------------------------------------

fn prob_loss(
    cost: &[f64],
    shape: (usize, usize, usize, usize),
    p: &ProbVolumeParams,
    g_up: &[f64],
    g_p: &[f64],
) -> f64 {
    let c = Array4::from_shape_vec(shape, cost.to_vec()).unwrap();
    let out = prob_volume::forward(c.view(), p).unwrap();
    dot(out.upsampled_cost.as_slice().unwrap(), g_up)
        + dot(out.depth_probability.as_slice().unwrap(), g_p)
}

#[test]
fn prob_volume_backward_matches_central_differences_and_adjoint() {
    let p = ProbVolumeParams {
        profile: Profile::Upstream,
        scale: [3, 2, 4],
    };
    let shape = (2, 3, 2, 3);
    let mut rng = SeededRng::new(21);
    let cost = rng.uniform_vec(2 * 3 * 2 * 3, -2.0, 2.0);
    let out_len = 2 * 9 * 4 * 12;
    let g_up = rng.uniform_vec(out_len, -1.0, 1.0);
    let g_p = rng.uniform_vec(out_len, -1.0, 1.0);
    let c = Array4::from_shape_vec(shape, cost.clone()).unwrap();
    let gu = Array4::from_shape_vec((2, 9, 4, 12), g_up.clone()).unwrap();
    let gp = Array4::from_shape_vec((2, 9, 4, 12), g_p.clone()).unwrap();
    let d = prob_volume::backward(c.view(), &p, gu.view(), gp.view()).unwrap();
    let blocks = Blocks::single("cost", &[2, 3, 2, 3]);
    check_gradient(
        "prob_volume",
        |x| prob_loss(x, shape, &p, &g_up, &g_p),
        &cost,
        d.as_slice().unwrap(),
        &blocks,
        &FiniteDifference::default(),
    )
    .unwrap();
    // Adjoint of the upsampling alone (linear): J u = upsample(u) exactly.
    let u = rng.uniform_vec(cost.len(), -1.0, 1.0);
    let up = prob_volume::forward(Array4::from_shape_vec(shape, u.clone()).unwrap().view(), &p)
        .unwrap()
        .upsampled_cost;
    let zero = Array4::zeros((2, 9, 4, 12));
    let jt = prob_volume::backward(c.view(), &p, gu.view(), zero.view()).unwrap();
    check_adjoint(
        "upsampling",
        up.as_slice().unwrap(),
        &g_up,
        &u,
        jt.as_slice().unwrap(),
        Tolerance::new(1e-13, 1e-13),
    )
    .unwrap();
}

#[test]
fn prob_volume_keeps_the_input_at_aligned_corners_and_sums_to_one() {
    let p = ProbVolumeParams::for_profile(Profile::Upstream);
    let mut rng = SeededRng::new(22);
    let cost = Array4::from_shape_vec((1, 3, 2, 4), rng.uniform_vec(24, -5.0, 5.0)).unwrap();
    let out = prob_volume::forward(cost.view(), &p).unwrap();
    // 3 → 12 levels: output 0, 11/2 (not integer) ... only the corners are exact nodes.
    for (a, b, c) in [(0, 0, 0), (2, 1, 3), (0, 1, 0), (2, 0, 3)] {
        let o = (a * 11 / 2, b * 7, c * 15 / 3);
        assert_eq!(
            out.upsampled_cost[[0, o.0, o.1, o.2]],
            cost[[0, a, b, c]],
            "{a} {b} {c}"
        );
    }
    for y in 0..8 {
        for x in 0..16 {
            let s: f64 = (0..12).map(|w| out.depth_probability[[0, w, y, x]]).sum();
            assert!((s - 1.0).abs() < 1e-14);
        }
    }
    let bad = Array4::<f64>::zeros((1, 0, 2, 2));
    assert!(matches!(
        prob_volume::forward(bad.view(), &p),
        Err(Error::Shape { .. })
    ));
    let zero_scale = ProbVolumeParams {
        profile: Profile::Paper,
        scale: [4, 0, 4],
    };
    assert!(prob_volume::forward(cost.view(), &zero_scale)
        .unwrap_err()
        .to_string()
        .contains("scale[1]"));
}

// ---- BEV -------------------------------------------------------------------------

#[test]
fn bev_backward_matches_central_differences_and_is_the_adjoint() {
    for params in [
        BevParams::for_profile(Profile::Upstream),
        BevParams::for_profile(Profile::Paper),
        BevParams {
            profile: Profile::Paper,
            vertical_axis: 4,
            factor: 3,
        },
    ] {
        let mut shape = [1, 2, 3, 3, 4];
        shape[params.vertical_axis] = 9;
        let mut rng = SeededRng::new(31);
        let v = random(&mut rng, &shape, -1.0, 1.0)
            .into_dimensionality::<Ix5>()
            .unwrap();
        let out_shape = params.output_shape(&shape).unwrap();
        let g = random(&mut rng, &out_shape, -1.0, 1.0)
            .into_dimensionality::<Ix4>()
            .unwrap();
        let gf: Vec<f64> = g.iter().copied().collect();
        let x: Vec<f64> = v.iter().copied().collect();
        let analytic = bev::backward(v.view(), &params, g.view()).unwrap();
        let loss = |p: &[f64]| {
            let vv = Array5::from_shape_vec(v.raw_dim(), p.to_vec()).unwrap();
            dot(
                bev::forward(vv.view(), &params)
                    .unwrap()
                    .as_slice()
                    .unwrap(),
                &gf,
            )
        };
        check_gradient(
            "bev",
            loss,
            &x,
            &analytic.iter().copied().collect::<Vec<_>>(),
            &Blocks::single("volume", &shape),
            &FiniteDifference::default(),
        )
        .unwrap();
        let j_u: Vec<f64> = bev::forward(v.view(), &params)
            .unwrap()
            .iter()
            .copied()
            .collect();
        check_adjoint(
            "bev",
            &j_u,
            &gf,
            &x,
            &analytic.iter().copied().collect::<Vec<_>>(),
            Tolerance::new(1e-14, 1e-14),
        )
        .unwrap();
    }
}

#[test]
fn bev_merges_channel_major_height_minor() {
    let params = BevParams {
        profile: Profile::Upstream,
        vertical_axis: 2,
        factor: 1,
    };
    let v = Array5::from_shape_fn((1, 3, 4, 2, 2), |(_, c, h, y, x)| {
        (1000 * c + 100 * h + 10 * y + x) as f64
    });
    let out = bev::forward(v.view(), &params).unwrap();
    for c in 0..3 {
        for h in 0..4 {
            assert_eq!(out[[0, c * 4 + h, 1, 0]], (1000 * c + 100 * h + 10) as f64);
        }
    }
}

/// `forward_backward` (what `run` calls when a cotangent is given: the inputs are
/// checked once) gives the same bits as `forward` followed by `backward`, in both
/// profiles; and it rejects what they reject.
#[test]
fn forward_backward_is_forward_then_backward_bit_for_bit() {
    for s in [paper_setup(3), upstream_setup(4)] {
        let out = forward(
            s.v_st.view(),
            s.f_sem.view(),
            s.p_st.view(),
            s.proj.view(),
            &s.params,
        )
        .unwrap();
        let mut rng = SeededRng::new(17);
        let g = random(&mut rng, out.volume_3d.shape(), -1.0, 1.0)
            .into_dimensionality::<Ix5>()
            .unwrap();
        let grads = backward(
            s.v_st.view(),
            s.f_sem.view(),
            s.p_st.view(),
            s.proj.view(),
            &s.params,
            g.view(),
        )
        .unwrap();
        let both = |v: &Array5<f64>, g: &Array5<f64>| {
            forward_backward(
                v.view(),
                s.f_sem.view(),
                s.p_st.view(),
                s.proj.view(),
                &s.params,
                g.view(),
            )
        };
        let (out2, grads2) = both(&s.v_st, &g).unwrap();
        let bits = |a: &[f64]| a.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
        let flat = |a: &Array5<f64>| a.iter().copied().collect::<Vec<_>>();
        assert_eq!(bits(&flat(&out.volume_3d)), bits(&flat(&out2.volume_3d)));
        assert_eq!(out.valid, out2.valid);
        assert_eq!(
            bits(&flat(&grads.d_stereo_volume)),
            bits(&flat(&grads2.d_stereo_volume))
        );
        let f4 = |a: &Array4<f64>| a.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
        assert_eq!(
            f4(&grads.d_semantic_feature),
            f4(&grads2.d_semantic_feature)
        );
        assert_eq!(
            f4(&grads.d_depth_probability),
            f4(&grads2.d_depth_probability)
        );
        let mut bad = g.clone();
        bad[[0, 0, 0, 0, 0]] = f64::NAN;
        let e = both(&s.v_st, &bad).unwrap_err();
        assert!(e.to_string().contains("d_volume_3d"), "{e}");
        let mut bad_v = s.v_st.clone();
        bad_v[[0, 0, 0, 0, 0]] = f64::INFINITY;
        let e = both(&bad_v, &g).unwrap_err();
        assert!(e.to_string().contains("stereo_volume"), "{e}");
    }
}
