//! Registry adapter for the anchor set ([`crate::head3d::anchors`]).

use crate::float32::F32Judgement;
use crate::gradcheck::Tolerance;
use crate::head3d::anchors::{f32_model, generate, AnchorParams};
use crate::profile::Profile;
use crate::registry::{parse_params, ExampleSize, Inputs, Op, OpInfo, TensorDoc};
use crate::tensor::{to_dyn, TensorMap};
use crate::Result;

/// The anchors in the registry.
pub struct AnchorsOp;

/// Anchors are exact formulas of the parameters: f64 rounding only.
pub const TOLERANCE: Tolerance = Tolerance::new(1e-12, 1e-14);

const TENSORS: &[TensorDoc] = &[TensorDoc::output(
    "anchors",
    "(n_y, n_x, C, R, 7) [x, y, z, dx, dy, dz, heading]",
    "anchor[iy, ix, c, r]; flat index ((iy n_x + ix) C + c) R + r",
)];

impl Op for AnchorsOp {
    fn info(&self) -> OpInfo {
        OpInfo {
            name: "anchors",
            id: "anchors",
            equation: "supp. Sec. 1",
            title: "3D anchor set on the BEV grid (per class one size, two rotations)",
            spec_page: "spec/detection_head.md",
            module: "liga_ref::anchors",
            tensors: TENSORS,
        }
    }
    fn default_params(&self, profile: Profile) -> serde_json::Value {
        serde_json::to_value(AnchorParams::for_profile(profile)).expect("params serialize")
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
        let p: AnchorParams = parse_params(params, source)?;
        Inputs::of(self, inputs, source)?;
        let mut out = TensorMap::new();
        out.insert("anchors".into(), to_dyn(generate(&p)?));
        Ok(out)
    }
    fn example_inputs(
        &self,
        params: &serde_json::Value,
        _size: ExampleSize,
        _seed: u64,
        _with_cotangents: bool,
    ) -> Result<TensorMap> {
        // No inputs: the grid size lives in the parameters (paper size by default).
        let p: AnchorParams = parse_params(params, "params")?;
        p.validate()?;
        Ok(TensorMap::new())
    }
    fn f32_model(
        &self,
        params: &serde_json::Value,
        inputs: &TensorMap,
        results: &TensorMap,
    ) -> Result<Option<F32Judgement>> {
        let source = "float32 model";
        let p: AnchorParams = parse_params(params, source)?;
        Inputs::of(self, inputs, source)?;
        p.validate()?;
        let anchors = results
            .get("anchors")
            .ok_or_else(|| crate::Error::MissingTensor {
                name: "anchors".into(),
                file: format!("{source} (the oracle's results)"),
            })?;
        let shape = [p.grid[0], p.grid[1], p.classes.len(), p.rotations.len(), 7];
        if anchors.shape() != shape {
            return Err(crate::Error::shape(
                "anchors",
                format!("{shape:?}"),
                anchors.shape(),
            ));
        }
        Ok(Some(f32_model::judge(&p, anchors)))
    }
}
