//! Registry adapter for the BEV reshape ([`crate::bev`]).

use ndarray::{Ix4, Ix5};

use crate::bev::{backward, forward, BevParams};
use crate::float32::{F32Judgement, UNIT_ROUNDOFF};
use crate::gradcheck::Tolerance;
use crate::profile::Profile;
use crate::registry::{parse_params, result, ExampleSize, Inputs, Op, OpInfo, TensorDoc};
use crate::rng::SeededRng;
use crate::tensor::{from_flat, to_dyn, TensorMap};
use crate::Result;

/// The BEV reshape in the registry.
pub struct BevOp;

/// Tolerance for f64 candidates: a mean of `f` values; `sum / f` and `sum · (1/f)`
/// differ by an ulp.
pub const TOLERANCE: Tolerance = Tolerance::new(1e-14, 1e-14);

/// The tensors of [`BevOp`].
const BEV_TENSORS: &[TensorDoc] = &[
    TensorDoc::input(
        "volume",
        "(N, C, A2, A3, A4)",
        "3D volume (vertical axis per params)",
    ),
    TensorDoc::cotangent("d_bev", "(N, C*H', R1, R2)", "seed gradient of bev"),
    TensorDoc::output("bev", "(N, C*H', R1, R2)", "F_BEV, channel c*H' + h'"),
    TensorDoc::gradient("d_volume", "(N, C, A2, A3, A4)", "dL/dvolume"),
];

impl Op for BevOp {
    fn info(&self) -> OpInfo {
        OpInfo {
            name: "bev",
            id: "bev",
            equation: "F_BEV (Sec. 3.1, Table 1)",
            title: "3D volume to BEV: height pooling + channel-major merge",
            spec_page: "spec/voxel_resample.md",
            module: "liga_ref::bev",
            tensors: BEV_TENSORS,
        }
    }
    fn default_params(&self, profile: Profile) -> serde_json::Value {
        serde_json::to_value(BevParams::for_profile(profile)).expect("params serialize")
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
        let p: BevParams = parse_params(params, source)?;
        let x = Inputs::of(self, inputs, source)?.finiteness_checked_by_math();
        let volume = x.get::<Ix5>("volume")?;
        let g = x.cotangent::<Ix4>("d_bev")?;
        let bev = forward(volume, &p)?;
        let mut map = TensorMap::new();
        if let Some(g) = g {
            map.insert("d_volume".into(), to_dyn(backward(volume, &p, g)?));
        }
        map.insert("bev".into(), to_dyn(bev));
        Ok(map)
    }
    fn example_inputs(
        &self,
        params: &serde_json::Value,
        size: ExampleSize,
        seed: u64,
        with_cotangents: bool,
    ) -> Result<TensorMap> {
        let p: BevParams = parse_params(params, "params")?;
        p.validate()?;
        // Grid extents in layout order (n_z, n_y, n_x) of each profile's grid.
        let grid = match (size, p.vertical_axis) {
            (ExampleSize::Toy, _) => [8, 3, 5],
            (ExampleSize::Paper, 2) => [20, 304, 288],
            (ExampleSize::Paper, _) => [288, 20, 300],
        };
        let mut shape = vec![1, if size == ExampleSize::Toy { 2 } else { 32 }];
        shape.extend_from_slice(&grid);
        if size == ExampleSize::Toy {
            shape.swap(2, p.vertical_axis);
        }
        let mut rng = SeededRng::new(seed);
        let mut map = TensorMap::new();
        let len = shape.iter().product();
        map.insert(
            "volume".into(),
            from_flat(&shape, rng.uniform_vec(len, -1.0, 1.0))?,
        );
        if with_cotangents {
            let out = p.output_shape(&shape)?;
            let len = out.iter().product();
            map.insert(
                "d_bev".into(),
                from_flat(&out, rng.uniform_vec(len, -1.0, 1.0))?,
            );
        }
        Ok(map)
    }
    /// The float32 model (`spec/voxel_resample.md`, "Float32 error model"): `bev` is a
    /// mean of `f` rounded inputs, so it errs by `u · Σ|V| + u · |bev|` (the inputs'
    /// rounding and a sum of `f` terms, `f · u · mean|V|`, then the division);
    /// `d_volume = d_bev / f` by `2u · |d_volume|`. No decisions.
    fn f32_model(
        &self,
        params: &serde_json::Value,
        inputs: &TensorMap,
        results: &TensorMap,
    ) -> Result<Option<F32Judgement>> {
        let source = "float32 model";
        let p: BevParams = parse_params(params, source)?;
        let x = Inputs::of(self, inputs, source)?.finiteness_checked_by_math();
        let volume = x.get::<Ix5>("volume")?;
        let mean_abs = forward(volume.mapv(f64::abs).view(), &p)?;
        let bev = result::<Ix4>(self, results, "bev")?;
        let f = p.factor as f64;
        let u = UNIT_ROUNDOFF;
        let mut j = F32Judgement::new();
        let bound = ndarray::Zip::from(&mean_abs)
            .and(&bev)
            .map_collect(|&m, &b| f * u * m + u * b.abs());
        j.bound("bev", to_dyn(bound));
        if let Some(d) = results.get("d_volume") {
            j.bound("d_volume", d.mapv(|g| 2.0 * u * g.abs()));
        }
        Ok(Some(j))
    }
}
