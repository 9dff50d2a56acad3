//! `liga-ref trace generate`: the golden trace of one step (`spec/trace.md`, "`liga-ref
//! trace generate`"). The cut, data and state tensors are drawn from the seed (ChaCha via
//! [`SeededRng`]); every other tensor is the oracle's value chained through the graph.
//! Every node's inputs (edge-fed ones too), outputs and gradients are written under the
//! node, so that each node stands alone in the file.

use std::collections::BTreeMap;

use ndarray::{ArrayD, IxDyn};
use serde_json::{json, Value};

use crate::profile::Profile;
use crate::registry::{ExampleSize, Role};
use crate::rng::SeededRng;
use crate::tensor::{from_flat, TensorMap, TensorViews};
use crate::trace::format::{member, Header};
use crate::trace::graph::{graph, Graph, Node, Source, Step, Transform};
use crate::{Error, Result};

/// The sizes of the drawn tensors.
struct Sizes {
    /// Ground-truth boxes per sample.
    boxes: usize,
    /// Channels of C6 (the volume after the 3D convolution).
    c6: usize,
    /// Channels of the BEV feature C7 and its LiDAR twin.
    c_bev: usize,
    /// Low-resolution cost `(D, H, W)` (C3).
    cost: [usize; 3],
    /// Stereo volume `(C, D, H, W)` (C2) and semantic feature channels (C4).
    stereo: [usize; 4],
    semantic_channels: usize,
}

fn sizes(size: ExampleSize) -> Sizes {
    match size {
        ExampleSize::Toy => Sizes {
            boxes: 3,
            c6: 2,
            c_bev: 3,
            cost: [2, 2, 2],
            stereo: [2, 4, 2, 2],
            semantic_channels: 2,
        },
        ExampleSize::Paper => Sizes {
            boxes: 8,
            c6: 32,
            c_bev: 64,
            cost: [72, 80, 312],
            stereo: [32, 72, 80, 312],
            semantic_channels: 32,
        },
    }
}

/// Sets `value` at the JSON path `path` (object keys) of `v`.
fn set(v: &mut Value, path: &[&str], value: Value) {
    let mut cur = v;
    for key in &path[..path.len() - 1] {
        cur = &mut cur[*key];
    }
    cur[path[path.len() - 1]] = value;
}

/// The parameters of every node: the graph's defaults, shrunk for the toy size so that
/// the whole step fits in tens of kilobytes while every edge still connects.
pub fn node_params(g: &Graph, size: ExampleSize) -> BTreeMap<String, Value> {
    let mut out = BTreeMap::new();
    let upstream = g.profile == Profile::Upstream;
    for n in &g.nodes {
        let mut p = n.default_params.clone();
        if size == ExampleSize::Toy {
            // The toy step: a 4 x 4 BEV grid over the profile's range, 8 depth levels
            // after upsampling (2 before), 4 in the stereo volume, a 32 x 64 image for
            // the 2D head.
            let offset = if upstream { 0.5 } else { 0.0 };
            let bins = |v_d: f64, count: usize| json!({"z_min": 2.0, "v_d": v_d, "count": count, "offset": offset});
            match n.op.name() {
                "plane-sweep" => set(&mut p, &["depth_bins"], bins(14.4, 4)),
                "voxel-resample" => {
                    if upstream {
                        set(&mut p, &["grid", "voxel_size"], json!([14.4, 15.2, 0.5]));
                        set(&mut p, &["grid", "shape"], json!([4, 4, 8]));
                    } else {
                        set(&mut p, &["grid", "voxel_size"], json!([15.0, 0.5, 14.4]));
                        set(&mut p, &["grid", "shape"], json!([4, 8, 4]));
                        set(
                            &mut p,
                            &["stereo", "depth", "bins", "levels"],
                            bins(14.4, 4),
                        );
                        set(
                            &mut p,
                            &["probability", "depth", "bins", "levels"],
                            bins(7.2, 8),
                        );
                    }
                }
                "depth-loss" | "depth-estimate" => set(&mut p, &["depth_bins"], bins(7.2, 8)),
                "imitation-mask" => {
                    let grid = if n.name.ends_with(":volume") {
                        json!([2, 4, 4])
                    } else {
                        json!([4, 4])
                    };
                    set(&mut p, &["grid"], grid);
                }
                "anchors" => set(&mut p, &["grid"], json!([4, 4])),
                "targets-2d" => set(&mut p, &["image_size"], json!([32, 64])),
                "anchors-2d" => {
                    let toy = crate::head2d::op::toy_anchor_params();
                    set(&mut p, &["image_size"], json!([32, 64]));
                    set(&mut p, &["strides"], json!(toy.strides));
                    set(&mut p, &["anchor_scale"], json!(toy.anchor_scale));
                }
                _ => {}
            }
        }
        out.insert(n.name.to_string(), p);
    }
    out
}

fn draw(rng: &mut SeededRng, shape: &[usize], lo: f64, hi: f64) -> Result<ArrayD<f64>> {
    let len = shape.iter().product();
    from_flat(shape, rng.uniform_vec(len, lo, hi))
}

/// The drawn scene shared by the nodes that read the ground truth.
struct Scene {
    boxes: ArrayD<f64>,
    classes: ArrayD<f64>,
}

fn shape_of(store: &TensorMap, node: &str, tensor: &str) -> Result<Vec<usize>> {
    store
        .get(&member(node, tensor))
        .map(|a| a.shape().to_vec())
        .ok_or_else(|| {
            Error::param(
                format!("{node}/{tensor}"),
                "needed to draw a cut tensor but not computed",
            )
        })
}

/// A 2D head projection for an image of `h x w` pixels: the KITTI-like example P2 with
/// rows 0 and 1 scaled from the 320 x 1248 crop.
fn projection_2d(h: f64, w: f64) -> ArrayD<f64> {
    let p = crate::head2d::op::example_projection();
    let s = [w / 1248.0, h / 320.0, 1.0];
    ArrayD::from_shape_fn(IxDyn(&[3, 4]), |i| p[(i[0], i[1])] * s[i[0]])
}

/// Draws one external (cut, data or state) tensor of `node`.
#[allow(clippy::too_many_arguments)]
fn draw_external(
    node: &Node,
    tensor: &str,
    params: &Value,
    size: ExampleSize,
    profile: Profile,
    seed: u64,
    rng: &mut SeededRng,
    store: &TensorMap,
    scene: &Scene,
    example: &mut Option<TensorMap>,
) -> Result<ArrayD<f64>> {
    let s = sizes(size);
    let n = 1usize;
    let from_example = |example: &mut Option<TensorMap>| -> Result<ArrayD<f64>> {
        if example.is_none() {
            *example = Some(node.op.example_inputs(params, size, seed, true)?);
        }
        example
            .as_ref()
            .and_then(|m| m.get(tensor))
            .cloned()
            .ok_or_else(|| {
                Error::param(node.name, format!("the example inputs have no `{tensor}`"))
            })
    };
    match (node.op.name(), tensor) {
        ("plane-sweep", _) | ("kitti-eval", _) => from_example(example),
        ("prob-volume", "cost") => {
            let [d, h, w] = s.cost;
            draw(rng, &[n, d, h, w], -2.0, 2.0)
        }
        ("depth-loss" | "depth-metrics", "depth_gt") => {
            let shape = if node.op.name() == "depth-loss" {
                shape_of(store, "prob-volume", "upsampled_cost")?
            } else {
                shape_of(store, "depth-estimate", "depth_local")
                    .map(|s| vec![0, s[0], s[1], s[2]])?
            };
            let (h, w) = (shape[2], shape[3]);
            let mut v = Vec::with_capacity(n * h * w);
            for _ in 0..n * h * w {
                v.push(if rng.uniform01() < 0.3 {
                    0.0
                } else {
                    rng.uniform(2.5, 57.0)
                });
            }
            from_flat(&[n, h, w], v)
        }
        ("depth-metrics", "box_id") => {
            let s3 = shape_of(store, "depth-estimate", "depth_local")?;
            let mut v = Vec::new();
            for _ in 0..s3.iter().product::<usize>() {
                v.push(if rng.uniform01() < 0.6 {
                    0.0
                } else {
                    (1 + rng.below(scene.boxes.shape()[1] as u64)) as f64
                });
            }
            from_flat(&s3, v)
        }
        ("voxel-resample", "stereo_volume") => {
            let [c, d, h, w] = s.stereo;
            let d = match &params["stereo"]["depth"]["bins"]["levels"]["count"] {
                Value::Number(k) => k.as_u64().unwrap_or(d as u64) as usize,
                _ => d,
            };
            draw(rng, &[n, c, d, h, w], -1.0, 1.0)
        }
        ("voxel-resample", "semantic_feature") => {
            let [_, _, h, w] = s.stereo;
            draw(rng, &[n, s.semantic_channels, h, w], -1.0, 1.0)
        }
        ("voxel-resample", "projection") => {
            let [_, _, h, w] = s.stereo;
            let p = match (profile, size) {
                (Profile::Paper, ExampleSize::Paper) => {
                    crate::voxel_resample::op::feature_projection(
                        crate::voxel_resample::op::KITTI_CROP_TOP,
                        4.0,
                    )
                }
                (Profile::Paper, ExampleSize::Toy) => {
                    crate::voxel_resample::op::toy_feature_projection(h, w)
                }
                (Profile::Upstream, _) => {
                    crate::voxel_resample::op::cropped_p2(crate::voxel_resample::op::KITTI_CROP_TOP)
                }
            };
            Ok(crate::voxel_resample::op::projection_tensor(&p, n).into_dyn())
        }
        ("voxel-resample", "d_volume_3d") => {
            let p: crate::voxel_resample::VoxelResampleParams =
                serde_json::from_value(params.clone())
                    .map_err(|e| Error::param("voxel-resample params", e.to_string()))?;
            let (nz, ny, nx) = p.grid.layout_dims();
            let [c, ..] = s.stereo;
            draw(rng, &[n, c + s.semantic_channels, nz, ny, nx], -1.0, 1.0)
        }
        ("bev", "volume") => {
            let v = shape_of(store, "voxel-resample", "volume_3d")?;
            draw(rng, &[n, s.c6, v[2], v[3], v[4]], -1.0, 1.0)
        }
        ("bev", "d_bev") => {
            let v = shape_of(store, "bev", "volume")?;
            let axis = params["vertical_axis"].as_u64().unwrap_or(2) as usize;
            let factor = params["factor"].as_u64().unwrap_or(1).max(1) as usize;
            let others: Vec<usize> = (2..5).filter(|&a| a != axis).map(|a| v[a]).collect();
            let h = v.get(axis).copied().unwrap_or(0) / factor;
            draw(rng, &[n, v[1] * h, others[0], others[1]], -1.0, 1.0)
        }
        ("imitation-mask" | "target-assign", "boxes" | "gt_boxes") => Ok(scene.boxes.clone()),
        ("target-assign", "gt_classes") => Ok(scene.classes.clone()),
        ("imitation", t) => {
            let bev = shape_of(store, "imitation-mask:bev", "fg_mask")?;
            let vol = shape_of(store, "imitation-mask:volume", "fg_mask")?;
            let (cb, cv) = (s.c_bev, s.c6);
            let lidar = |rng: &mut SeededRng, shape: &[usize]| -> Result<ArrayD<f64>> {
                // A fifth of the cells empty (all channels zero), as LiDAR features are.
                let mut a = draw(rng, shape, -1.0, 1.0)?;
                let cells: usize = shape[2..].iter().product();
                let c = shape[1];
                let flat = a
                    .as_slice_mut()
                    .ok_or_else(|| Error::param("draw", "not contiguous"))?;
                for b in 0..shape[0] {
                    for cell in 0..cells {
                        if rng.uniform01() < 0.2 {
                            for ch in 0..c {
                                flat[(b * c + ch) * cells + cell] = 0.0;
                            }
                        }
                    }
                }
                Ok(a)
            };
            match t {
                "stereo_bev" => draw(rng, &[n, cb, bev[1], bev[2]], -1.0, 1.0),
                "lidar_bev" => lidar(rng, &[n, cb, bev[1], bev[2]]),
                "weight_bev" => draw(rng, &[cb, cb], -0.5, 0.5),
                "bias_bev" => draw(rng, &[cb], -0.2, 0.2),
                "scale_bev" => draw(rng, &[cb], 0.5, 2.0),
                "stereo_volume" => draw(rng, &[n, cv, vol[1], vol[2], vol[3]], -1.0, 1.0),
                "lidar_volume" => lidar(rng, &[n, cv, vol[1], vol[2], vol[3]]),
                "weight_volume" => draw(rng, &[cv, cv], -0.5, 0.5),
                "bias_volume" => draw(rng, &[cv], -0.2, 0.2),
                "scale_volume" => draw(rng, &[cv], 0.5, 2.0),
                _ => Err(Error::param(node.name, format!("no rule to draw `{t}`"))),
            }
        }
        ("det-loss", t) => {
            let a = shape_of(store, "anchors", "anchors")?;
            let count: usize = a[..a.len() - 1].iter().product();
            match t {
                "cls_logits" => draw(rng, &[n, count, 3], -4.0, 1.0),
                "box_codes" => draw(rng, &[n, count, 7], -0.5, 0.5),
                "dir_logits" => draw(rng, &[n, count, 2], -2.0, 2.0),
                _ => Err(Error::param(node.name, format!("no rule to draw `{t}`"))),
            }
        }
        ("targets-2d", "gt_boxes") => {
            let m = scene.boxes.shape()[1];
            Ok(scene
                .boxes
                .index_axis(ndarray::Axis(0), 0)
                .to_owned()
                .into_shape_with_order(IxDyn(&[m, 7]))
                .map_err(|e| Error::param("scene", e.to_string()))?)
        }
        ("targets-2d", "projection") => {
            let hw = &params["image_size"];
            let (h, w) = (
                hw[0].as_f64().unwrap_or(320.0),
                hw[1].as_f64().unwrap_or(1248.0),
            );
            Ok(projection_2d(h, w))
        }
        ("assign-2d", "gt_labels") => Ok(scene
            .classes
            .index_axis(ndarray::Axis(0), 0)
            .mapv(|c| c - 1.0)
            .into_dyn()),
        ("loss-2d", t) => {
            let a = shape_of(store, "anchors-2d", "anchors")?[0];
            match t {
                "cls_logits" => draw(rng, &[a, 3], -4.0, 1.0),
                "box_deltas" => draw(rng, &[a, 4, 3], -0.3, 0.3),
                "centerness_logits" => draw(rng, &[a], -1.0, 1.0),
                _ => Err(Error::param(node.name, format!("no rule to draw `{t}`"))),
            }
        }
        ("decode-detections", t) => {
            let a = shape_of(store, "anchors", "anchors")?;
            let count: usize = a[..a.len() - 1].iter().product();
            match t {
                "box_codes" => draw(rng, &[count, 7], -0.5, 0.5),
                "dir_logits" => draw(rng, &[count, 2], -2.0, 2.0),
                "cls_logits" => draw(rng, &[count, 3], -5.0, 2.0),
                _ => Err(Error::param(node.name, format!("no rule to draw `{t}`"))),
            }
        }
        (op, t) => Err(Error::param(
            node.name,
            format!("no rule to draw `{t}` of `{op}`"),
        )),
    }
}

/// Resolves a non-external input from the store (edges, zeros, one, loss gradients).
fn internal_input(
    node: &Node,
    tensor: &str,
    source: Source,
    store: &TensorMap,
    resolved: &TensorMap,
    loss_gradients: &TensorMap,
) -> Result<ArrayD<f64>> {
    match source {
        Source::Edge {
            node: src,
            tensor: t,
            transform,
        } => {
            let a = store.get(&member(src, t)).ok_or_else(|| {
                Error::param(
                    node.name,
                    format!("edge source `{src}/{t}` was not computed"),
                )
            })?;
            let shape = a.shape().to_vec();
            let new = match transform {
                Transform::None => None,
                Transform::FlattenRows7 => Some(vec![a.len() / 7, 7]),
                Transform::SplitChannels { by_columns_of } => {
                    let c = resolved
                        .get(by_columns_of)
                        .map(|w| w.shape()[1])
                        .ok_or_else(|| {
                            Error::param(node.name, format!("`{by_columns_of}` first"))
                        })?;
                    Some(vec![shape[0], c, shape[1] / c, shape[2], shape[3]])
                }
            };
            match new {
                None => Ok(a.clone()),
                Some(s) => a
                    .clone()
                    .into_shape_with_order(IxDyn(&s))
                    .map_err(|e| Error::param(node.name, e.to_string())),
            }
        }
        Source::LossGradient(term) => loss_gradients
            .get(&format!("d_{term}"))
            .cloned()
            .ok_or_else(|| Error::param(node.name, format!("no d_{term}"))),
        Source::ZeroLike(like) => resolved
            .get(like)
            .map(|a| ArrayD::zeros(a.raw_dim()))
            .ok_or_else(|| Error::param(node.name, format!("zero like `{like}` first"))),
        Source::One => Ok(ArrayD::from_elem(IxDyn(&[]), 1.0)),
        _ => Err(Error::param(node.name, format!("`{tensor}` is external"))),
    }
}

/// The header of the generated trace: every node's full parameters.
pub fn header(profile: Profile, step: Step, size: ExampleSize, seed: u64) -> Header {
    let g = graph(profile, step);
    Header {
        profile,
        step,
        params: node_params(&g, size),
        implementation: Some(format!(
            "liga-ref {} (oracle): trace generate --size {} --seed {seed}",
            env!("CARGO_PKG_VERSION"),
            match size {
                ExampleSize::Toy => "toy",
                ExampleSize::Paper => "paper",
            }
        )),
    }
}

/// The members the generator must keep after their node ran: edge sources, and the
/// tensors whose shapes the drawing rules read.
fn kept_members(g: &Graph) -> std::collections::BTreeSet<String> {
    let mut keep: std::collections::BTreeSet<String> = g
        .nodes
        .iter()
        .flat_map(|n| n.inputs.iter())
        .filter_map(|i| match i.source {
            Source::Edge { node, tensor, .. } => Some(member(node, tensor)),
            _ => None,
        })
        .collect();
    for m in [
        "prob-volume/upsampled_cost",
        "depth-estimate/depth_local",
        "voxel-resample/volume_3d",
        "bev/volume",
        "imitation-mask:bev/fg_mask",
        "imitation-mask:volume/fg_mask",
        "anchors/anchors",
        "anchors-2d/anchors",
    ] {
        keep.insert(m.to_string());
    }
    keep
}

/// Generates the members of the trace of one step (the header is [`header`]). `emit`
/// receives every member in file order: node by node in pipeline order, within a node
/// its inputs in the graph's order, then its results by name.
pub fn generate(
    profile: Profile,
    step: Step,
    size: ExampleSize,
    seed: u64,
    emit: &mut dyn FnMut(&str, &ArrayD<f64>) -> Result<()>,
) -> Result<()> {
    let g = graph(profile, step);
    let params = node_params(&g, size);
    let keep = kept_members(&g);
    let mut rng = SeededRng::new(seed);
    let s = sizes(size);
    let (boxes, classes) = crate::target_assign::op::random_gt(
        &mut rng,
        1,
        s.boxes,
        &[6.0, -20.0, -3.0, 45.0, 20.0, 1.0],
    );
    let scene = Scene {
        boxes: boxes.into_dyn(),
        classes: classes.into_dyn(),
    };
    let loss_gradients = if step == Step::Train {
        let tl = g
            .node("total-loss")
            .ok_or_else(|| Error::param("graph", "no total-loss"))?;
        let mut inputs = TensorMap::new();
        for i in &tl.inputs {
            let v = if i.tensor == "d_L" { 1.0 } else { 0.0 };
            inputs.insert(i.tensor.to_string(), ArrayD::from_elem(IxDyn(&[]), v));
        }
        tl.op
            .run(&params["total-loss"], &inputs, "derived loss gradients")?
    } else {
        TensorMap::new()
    };
    // The computed tensors later nodes read, by member (the rest is written and freed).
    let mut store = TensorMap::new();
    // Two sweeps: the forward in pipeline order (no cotangents), which gives every
    // forward edge its value; then, in reverse pipeline order, every node again with
    // its cotangents (a node's cotangents come from later nodes' gradients), whose
    // inputs and results are written.
    for backward in [false, true] {
        let order: Vec<usize> = if backward {
            (0..g.nodes.len()).rev().collect()
        } else {
            (0..g.nodes.len()).collect()
        };
        for k in order {
            let node = &g.nodes[k];
            let p = &params[node.name];
            let mut resolved = TensorMap::new();
            let mut example: Option<TensorMap> = None;
            let node_seed = seed.wrapping_mul(1000).wrapping_add(k as u64);
            let is_cot = |t: &str| node.role_of(t) == Some(Role::Cotangent);
            // Externals first, then edges and constants, then zero-like and split
            // (they need another input); cotangents only in the backward sweep.
            let rank = |i: &&crate::trace::graph::NodeInput| match i.source {
                _ if i.source.is_external() => 0,
                Source::ZeroLike(_) => 2,
                Source::Edge {
                    transform: Transform::SplitChannels { .. },
                    ..
                } => 2,
                _ => 1,
            };
            let mut inputs: Vec<_> = node
                .inputs
                .iter()
                .filter(|i| backward || !is_cot(i.tensor))
                .collect();
            inputs.sort_by_key(rank);
            for i in inputs {
                let m = member(node.name, i.tensor);
                let v = if let Some(v) = store.get(&m) {
                    // Drawn in the forward sweep.
                    v.clone()
                } else if i.source.is_external() {
                    draw_external(
                        node,
                        i.tensor,
                        p,
                        size,
                        profile,
                        node_seed,
                        &mut rng,
                        &store,
                        &scene,
                        &mut example,
                    )?
                } else {
                    internal_input(node, i.tensor, i.source, &store, &resolved, &loss_gradients)?
                };
                if !backward && i.source.is_external() {
                    store.insert(m, v.clone());
                }
                resolved.insert(i.tensor.to_string(), v);
            }
            let views: TensorViews = resolved
                .iter()
                .map(|(k, v)| (k.clone(), v.view()))
                .collect();
            let results = node
                .op
                .run_views_selected(
                    p,
                    &views,
                    &format!("trace generate, node `{}`", node.name),
                    false,
                )
                .map_err(|e| Error::param(node.name, e.to_string()))?;
            drop(views);
            if backward {
                // Each tensor once: a node's external inputs and its results; the other
                // inputs are resolved from their sources (edges, loss gradients, zeros,
                // the seed 1) by the resolution rule.
                for i in node.inputs.iter().filter(|i| i.source.is_external()) {
                    emit(&member(node.name, i.tensor), &resolved[i.tensor])?;
                }
                for (name, v) in &results {
                    if node.role_of(name).is_some_and(Role::is_result) {
                        emit(&member(node.name, name), v)?;
                    }
                }
            }
            for (name, v) in resolved.into_iter().chain(results) {
                let m = member(node.name, &name);
                if keep.contains(&m) {
                    store.insert(m, v);
                }
            }
        }
    }
    Ok(())
}

/// The toy trace in `fixtures/`, written by `liga-ref generate` and covered by
/// `generate --check`: the upstream profile's training step, seed 0.
pub const TOY_FIXTURE: &str = "trace_toy_train_upstream.npz";

/// The bytes of [`TOY_FIXTURE`]: the members of `trace generate --size toy --seed 0`
/// (upstream, training step), deflate-compressed as `numpy.savez_compressed` writes
/// them (every reader of a trace, `np.load` included, reads both), so that the
/// committed file stays in the tens of kilobytes (about 90 KB against 153 KB stored;
/// float64 random draws compress little, the per-member headers much).
pub fn toy_fixture_bytes() -> Result<Vec<u8>> {
    trace_bytes_as(Profile::Upstream, Step::Train, ExampleSize::Toy, 0, true)
}

/// A generated trace as the bytes of its `.npz` file (what `trace generate` writes:
/// uncompressed, so that a paper-size trace is read without inflating it).
pub fn trace_bytes(profile: Profile, step: Step, size: ExampleSize, seed: u64) -> Result<Vec<u8>> {
    trace_bytes_as(profile, step, size, seed, false)
}

fn trace_bytes_as(
    profile: Profile,
    step: Step,
    size: ExampleSize,
    seed: u64,
    compressed: bool,
) -> Result<Vec<u8>> {
    use ndarray_npy::NpzWriter;
    let h = header(profile, step, size, seed);
    let cursor = std::io::Cursor::new(Vec::new());
    let mut writer = if compressed {
        NpzWriter::new_compressed(cursor)
    } else {
        NpzWriter::new(cursor)
    };
    let bytes: ndarray::Array1<u8> = h.to_json().into_bytes().into();
    let fail = |e: ndarray_npy::WriteNpzError| Error::param("trace", e.to_string());
    writer
        .add_array(crate::trace::format::HEADER_MEMBER, &bytes)
        .map_err(fail)?;
    generate(profile, step, size, seed, &mut |name, array| {
        writer.add_array(name, array).map_err(fail)
    })?;
    Ok(writer.finish().map_err(fail)?.into_inner())
}
