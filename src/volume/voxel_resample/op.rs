//! Registry adapter for Eq. 2 ([`crate::voxel_resample`]): tensor names, JSON
//! parameters, example inputs.

use ndarray::{Array3, Ix3, Ix4, Ix5};

use crate::float32::F32Judgement;
use crate::gradcheck::Tolerance;
use crate::profile::Profile;
use crate::registry::{parse_params, reject_unknown_inputs, ExampleSize, Op, OpInfo, TensorDoc};
use crate::rng::SeededRng;
use crate::tensor::{from_flat, to_dyn, view, views_of, TensorMap, TensorViews};
use crate::voxel_resample::{f32_model, forward, forward_backward, DepthRule, VoxelResampleParams};
use crate::Result;

/// Eq. 2 in the registry.
pub struct VoxelResampleOp;

/// KITTI's P2 of a typical drive (`calib/000000.txt` of the object benchmark),
/// image pixels: `f = 721.5377`, principal point (609.5593, 172.854).
pub const KITTI_P2: [[f64; 4]; 3] = [
    [721.5377, 0.0, 609.5593, 44.85728],
    [0.0, 721.5377, 172.854, 0.2163791],
    [0.0, 0.0, 1.0, 0.002745884],
];

/// Rows upstream's crop removes from the top of a 375-row KITTI image to keep the
/// bottom 320 (`random_crop` with `MIN_REL_Y = MAX_REL_Y = 1`).
pub const KITTI_CROP_TOP: f64 = 55.0;

/// P2 after removing `crop_top` rows (`v' = v − crop_top`): row 1 minus `crop_top`
/// times row 2.
pub fn cropped_p2(crop_top: f64) -> [[f64; 4]; 3] {
    let mut p = KITTI_P2;
    for c in 0..4 {
        p[1][c] -= crop_top * p[2][c];
    }
    p
}

/// K_F of the paper profile: the cropped P2 with rows 0 and 1 divided by the feature
/// stride `s_F` (feature pixel `i` sits at image pixel `s_F · i`).
pub fn feature_projection(crop_top: f64, stride: f64) -> [[f64; 4]; 3] {
    let mut p = cropped_p2(crop_top);
    for r in 0..2 {
        for c in 0..4 {
            p[r][c] /= stride;
        }
    }
    p
}

/// K_F of the paper profile scaled to a toy stereo volume of `h_st x w_st` feature
/// pixels: row 0 (`u`) times `w_st / 312` and row 1 (`v`) times `h_st / 80`, so the
/// field of view that covers the paper's 80 x 312 feature map covers the toy one
/// (the full-size K_F leaves almost every voxel outside an 8 x 4 tensor).
pub fn toy_feature_projection(h_st: usize, w_st: usize) -> [[f64; 4]; 3] {
    let mut p = feature_projection(KITTI_CROP_TOP, 4.0);
    let (h_img, w_img) = crate::plane_sweep::op::PAPER_IMAGE_SIZE;
    let scale = [
        w_st as f64 / (w_img as f64 / 4.0),
        h_st as f64 / (h_img as f64 / 4.0),
    ];
    for r in 0..2 {
        for c in 0..4 {
            p[r][c] *= scale[r];
        }
    }
    p
}

/// The projection tensor `(N, 3, 4)` repeating `p`.
pub fn projection_tensor(p: &[[f64; 4]; 3], n: usize) -> Array3<f64> {
    Array3::from_shape_fn((n, 3, 4), |(_, r, c)| p[r][c])
}

/// Tolerance for f64 candidates: each output is a sum of at most 8 products (times one
/// more product in the semantic half); an implementation that nests the interpolation
/// differently differs by a few ulp. The upstream normalisation composes two affine
/// maps, whose rounding moves sample positions by ~1e-13 px at W = 1248.
pub const TOLERANCE: Tolerance = Tolerance::new(1e-12, 1e-11);

/// The tensors of [`VoxelResampleOp`].
const VOXEL_RESAMPLE_TENSORS: &[TensorDoc] = &[
    TensorDoc::input("stereo_volume", "(N, C_st, D_st, H_st, W_st)", "V_st"),
    TensorDoc::input("semantic_feature", "(N, C_sem, H_sem, W_sem)", "F_sem"),
    TensorDoc::input("depth_probability", "(N, D_p, H_p, W_p)", "P_st"),
    TensorDoc::fixed_input("projection", "(N, 3, 4)", "K_F (paper) or P2 (upstream)"),
    TensorDoc::cotangent(
        "d_volume_3d",
        "(N, C_st + C_sem, n_z, n_y, n_x)",
        "seed gradient of volume_3d",
    ),
    TensorDoc::output(
        "volume_3d",
        "(N, C_st + C_sem, n_z, n_y, n_x)",
        "V_3d = [V_st part, F_sem * P_st part]",
    ),
    TensorDoc::intermediate(
        "projected",
        "(N, n_z, n_y, n_x, 3)",
        "(u, v, z_cam) of each voxel centre",
    ),
    TensorDoc::intermediate(
        "valid",
        "(N, n_z, n_y, n_x)",
        "1 where the voxel counts, else 0",
    )
    .mask(),
    TensorDoc::gradient("d_stereo_volume", "(N, C_st, D_st, H_st, W_st)", "dL/dV_st"),
    TensorDoc::gradient(
        "d_semantic_feature",
        "(N, C_sem, H_sem, W_sem)",
        "dL/dF_sem",
    ),
    TensorDoc::gradient(
        "d_depth_probability",
        "(N, D_p, H_p, W_p)",
        "dL/dP_st (true gradient; upstream detaches)",
    ),
];

impl Op for VoxelResampleOp {
    fn info(&self) -> OpInfo {
        OpInfo {
            name: "voxel-resample",
            id: "voxel_resample",
            equation: "Eq. 2",
            title: "stereo space to 3D volume",
            spec_page: "spec/voxel_resample.md",
            module: "liga_ref::voxel_resample",
            tensors: VOXEL_RESAMPLE_TENSORS,
        }
    }
    fn default_params(&self, profile: Profile) -> serde_json::Value {
        serde_json::to_value(VoxelResampleParams::for_profile(profile)).expect("params serialize")
    }
    fn default_tolerance(&self) -> (Tolerance, Tolerance) {
        (TOLERANCE, TOLERANCE)
    }
    fn run(
        &self,
        params: &serde_json::Value,
        inputs: &TensorMap,
        source: &str,
    ) -> Result<TensorMap> {
        self.run_views(params, &views_of(inputs), source)
    }
    fn run_views(
        &self,
        params: &serde_json::Value,
        inputs: &TensorViews,
        source: &str,
    ) -> Result<TensorMap> {
        let p: VoxelResampleParams = parse_params(params, source)?;
        reject_unknown_inputs(self, inputs, source)?;
        let v_st = view::<Ix5>(
            inputs,
            "stereo_volume",
            "(N, C_st, D_st, H_st, W_st)",
            source,
        )?;
        let f_sem = view::<Ix4>(
            inputs,
            "semantic_feature",
            "(N, C_sem, H_sem, W_sem)",
            source,
        )?;
        let p_st = view::<Ix4>(inputs, "depth_probability", "(N, D_p, H_p, W_p)", source)?;
        let proj = view::<Ix3>(inputs, "projection", "(N, 3, 4)", source)?;
        let mut map = TensorMap::new();
        let out = if inputs.contains_key("d_volume_3d") {
            let g = view::<Ix5>(
                inputs,
                "d_volume_3d",
                "(N, C_st + C_sem, n_z, n_y, n_x)",
                source,
            )?;
            // One pass over the inputs' checks for both directions (same bits as
            // `forward` then `backward`).
            let (out, grads) = forward_backward(
                v_st.view(),
                f_sem.view(),
                p_st.view(),
                proj.view(),
                &p,
                g.view(),
            )?;
            map.insert("d_stereo_volume".into(), to_dyn(grads.d_stereo_volume));
            map.insert(
                "d_semantic_feature".into(),
                to_dyn(grads.d_semantic_feature),
            );
            map.insert(
                "d_depth_probability".into(),
                to_dyn(grads.d_depth_probability),
            );
            out
        } else {
            forward(v_st.view(), f_sem.view(), p_st.view(), proj.view(), &p)?
        };
        map.insert("volume_3d".into(), to_dyn(out.volume_3d));
        map.insert("projected".into(), to_dyn(out.projected));
        map.insert("valid".into(), to_dyn(out.valid));
        Ok(map)
    }
    fn f32_model(
        &self,
        params: &serde_json::Value,
        inputs: &TensorMap,
        _results: &TensorMap,
    ) -> Result<Option<F32Judgement>> {
        let source = "float32 model";
        let p: VoxelResampleParams = parse_params(params, source)?;
        let inputs = views_of(inputs);
        let v_st = view::<Ix5>(
            &inputs,
            "stereo_volume",
            "(N, C_st, D_st, H_st, W_st)",
            source,
        )?;
        let f_sem = view::<Ix4>(
            &inputs,
            "semantic_feature",
            "(N, C_sem, H_sem, W_sem)",
            source,
        )?;
        let p_st = view::<Ix4>(&inputs, "depth_probability", "(N, D_p, H_p, W_p)", source)?;
        let proj = view::<Ix3>(&inputs, "projection", "(N, 3, 4)", source)?;
        let g = match inputs.contains_key("d_volume_3d") {
            true => Some(view::<Ix5>(
                &inputs,
                "d_volume_3d",
                "(N, C_st + C_sem, n_z, n_y, n_x)",
                source,
            )?),
            false => None,
        };
        Ok(Some(f32_model::judge(
            &p,
            v_st.view(),
            f_sem.view(),
            p_st.view(),
            proj.view(),
            g.as_ref().map(|g| g.view()),
        )))
    }
    fn example_inputs(
        &self,
        params: &serde_json::Value,
        size: ExampleSize,
        seed: u64,
        with_cotangents: bool,
    ) -> Result<TensorMap> {
        let p: VoxelResampleParams = parse_params(params, "params")?;
        p.validate()?;
        let levels = |rule: &DepthRule, default: usize| match rule {
            DepthRule::Bins { levels: bins } => bins.count,
            DepthRule::AlignCorners { .. } => default,
        };
        // (C_st, D_st, H_st, W_st), (C_sem, H_sem, W_sem), (D_p, H_p, W_p).
        let (c_st, h_st, w_st, c_sem, h_p, w_p, d_st_default, d_p_default) = match size {
            ExampleSize::Toy => (2, 4, 8, 2, 16, 32, 4, 16),
            ExampleSize::Paper => (32, 80, 312, 32, 320, 1248, 72, 288),
        };
        let d_st = levels(&p.stereo.depth, d_st_default);
        let d_p = levels(&p.probability.depth, d_p_default);
        let projection = match (p.profile, size) {
            (Profile::Paper, ExampleSize::Paper) => feature_projection(KITTI_CROP_TOP, 4.0),
            // K_F projects onto the paper's 80 x 312 feature map; scaled to the toy
            // tensors, so that the camera's field of view covers them too.
            (Profile::Paper, ExampleSize::Toy) => toy_feature_projection(h_st, w_st),
            // Upstream normalises by the full image size, whatever the tensors' sizes.
            (Profile::Upstream, _) => cropped_p2(KITTI_CROP_TOP),
        };
        let mut rng = SeededRng::new(seed);
        let mut map = TensorMap::new();
        let mut draw = |shape: &[usize], lo: f64, hi: f64| {
            let len = shape.iter().product();
            from_flat(shape, rng.uniform_vec(len, lo, hi))
        };
        map.insert(
            "stereo_volume".into(),
            draw(&[1, c_st, d_st, h_st, w_st], -1.0, 1.0)?,
        );
        map.insert(
            "semantic_feature".into(),
            draw(&[1, c_sem, h_st, w_st], -1.0, 1.0)?,
        );
        map.insert(
            "depth_probability".into(),
            draw(&[1, d_p, h_p, w_p], 0.0, 1.0)?,
        );
        if with_cotangents {
            let (n_z, n_y, n_x) = p.grid.layout_dims();
            map.insert(
                "d_volume_3d".into(),
                draw(&[1, c_st + c_sem, n_z, n_y, n_x], -1.0, 1.0)?,
            );
        }
        map.insert(
            "projection".into(),
            to_dyn(projection_tensor(&projection, 1)),
        );
        Ok(map)
    }
}
