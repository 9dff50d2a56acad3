//! The pipeline graph of one LIGA-Stereo step, written once (`spec/trace.md`, "The
//! pipeline graph"): the nodes (uses of the oracle's ops) in pipeline order, and for every
//! input of every node where its value comes from: the network (a cut), the batch, the
//! carried state, another node's tensor (an edge), the gradient of the total loss, or a
//! constant. `trace check`, `trace check --chain` and `trace generate` all read this one
//! description.

use crate::profile::Profile;
use crate::registry::{self, Op, Role};
use crate::{Error, Result};

/// Which step the trace records.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Step {
    /// One training step: forward, loss, and the backward of every differentiable op.
    Train,
    /// One inference step: forward, decoding, NMS, evaluation.
    Inference,
}

impl Step {
    /// The name in the trace header (`train`, `inference`).
    pub fn name(self) -> &'static str {
        match self {
            Step::Train => "train",
            Step::Inference => "inference",
        }
    }

    /// Parses a header value.
    pub fn parse(s: &str) -> Option<Step> {
        match s {
            "train" => Some(Step::Train),
            "inference" => Some(Step::Inference),
            _ => None,
        }
    }
}

/// How an edge's source tensor is reshaped before the consumer reads it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Transform {
    /// Read as is.
    None,
    /// `(..., 7)` flattened to `(A, 7)` (the anchor set as per-anchor rows).
    FlattenRows7,
    /// `(N, C·H', Y, X)` split to `(N, C, H', Y, X)`, with `C` the number of columns of
    /// the consumer's input named here (the BEV back to the pooled volume).
    SplitChannels {
        /// The consumer's input whose axis 1 gives `C`.
        by_columns_of: &'static str,
    },
}

/// Where a node's input comes from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Source {
    /// A tensor the network's own layers produce (or the gradient it sends back); the
    /// text names it.
    Cut(&'static str),
    /// The batch (ground truth, calibration, LiDAR depth).
    Data(&'static str),
    /// Carried between steps (the upstream running scales).
    State(&'static str),
    /// Tensor `tensor` of node `node` (an output, a gradient or a recorded input).
    Edge {
        /// The source node.
        node: &'static str,
        /// Its tensor.
        tensor: &'static str,
        /// The reshape on the way.
        transform: Transform,
    },
    /// `∂L/∂term`: the `total-loss` gradient `d_<term>`.
    LossGradient(&'static str),
    /// Identically zero in this profile; the shape of the node's input named here.
    ZeroLike(&'static str),
    /// The seed of the backward, 1.
    One,
}

impl Source {
    /// Whether the value can only come from the trace itself.
    pub fn is_external(self) -> bool {
        matches!(self, Source::Cut(_) | Source::Data(_) | Source::State(_))
    }

    /// A short description for tables.
    pub fn describe(self) -> String {
        match self {
            Source::Cut(what) => format!("cut ({what})"),
            Source::Data(what) => format!("data ({what})"),
            Source::State(what) => format!("state ({what})"),
            Source::Edge {
                node,
                tensor,
                transform,
            } => match transform {
                Transform::None => format!("edge {node}/{tensor}"),
                Transform::FlattenRows7 => format!("edge {node}/{tensor} flattened to (A, 7)"),
                Transform::SplitChannels { by_columns_of } => format!(
                    "edge {node}/{tensor} split (N, C·H', Y, X) -> (N, C, H', Y, X), C = columns of {by_columns_of}"
                ),
            },
            Source::LossGradient(term) => format!("loss-gradient {term}"),
            Source::ZeroLike(like) => format!("zero like {like}"),
            Source::One => "one".into(),
        }
    }
}

/// One input of a node.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct NodeInput {
    /// The op's tensor name.
    pub tensor: &'static str,
    /// Where it comes from.
    pub source: Source,
}

/// One use of an op in the step.
#[derive(Clone)]
pub struct Node {
    /// The node name: the op's kebab-case name, or `<op>:<place>`.
    pub name: &'static str,
    /// The op.
    pub op: &'static dyn Op,
    /// Whether the op's tensors carry the step's batch as their leading axis.
    pub batched: bool,
    /// Every input and cotangent the node reads in this step, in the op's order.
    pub inputs: Vec<NodeInput>,
    /// The node's default parameters (the op's profile defaults, or the place's).
    pub default_params: serde_json::Value,
}

impl std::fmt::Debug for Node {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Node")
            .field("name", &self.name)
            .field("op", &self.op.name())
            .field("batched", &self.batched)
            .field("inputs", &self.inputs)
            .finish()
    }
}

impl Node {
    /// The role the op gives `tensor`, if it has it.
    pub fn role_of(&self, tensor: &str) -> Option<Role> {
        self.op
            .tensors()
            .iter()
            .find(|d| d.name == tensor)
            .map(|d| d.role)
    }

    /// The node's input named `tensor`.
    pub fn input(&self, tensor: &str) -> Option<&NodeInput> {
        self.inputs.iter().find(|i| i.tensor == tensor)
    }

    /// Whether the op's layout of `tensor` starts with the batch axis.
    pub fn is_batched_tensor(&self, tensor: &str) -> bool {
        self.batched
            && self.op.tensors().iter().any(|d| {
                d.name == tensor && (d.layout.starts_with("(N,") || d.layout.starts_with("(B,"))
            })
    }
}

/// The step's graph in one profile.
#[derive(Clone, Debug)]
pub struct Graph {
    /// The profile.
    pub profile: Profile,
    /// The step.
    pub step: Step,
    /// The nodes in pipeline order.
    pub nodes: Vec<Node>,
}

impl Graph {
    /// The node called `name`.
    pub fn node(&self, name: &str) -> Option<&Node> {
        self.nodes.iter().find(|n| n.name == name)
    }

    /// The position of node `name` in pipeline order.
    pub fn position(&self, name: &str) -> Option<usize> {
        self.nodes.iter().position(|n| n.name == name)
    }
}

fn op(name: &str) -> &'static dyn Op {
    // Every name below is a registry name; a typo is a bug caught by the tests.
    registry::by_name(name).unwrap_or_else(|_| panic!("graph names unknown op `{name}`"))
}

fn input(tensor: &'static str, source: Source) -> NodeInput {
    NodeInput { tensor, source }
}

fn edge(node: &'static str, tensor: &'static str) -> Source {
    Source::Edge {
        node,
        tensor,
        transform: Transform::None,
    }
}

/// Builds a node with the op's profile defaults as its parameters.
fn node(
    name: &'static str,
    op_name: &str,
    profile: Profile,
    batched: bool,
    inputs: Vec<NodeInput>,
) -> Node {
    let op = op(op_name);
    Node {
        name,
        op,
        batched,
        inputs,
        default_params: op.default_params(profile),
    }
}

/// The default grid of the volume imitation pair's mask: the pooled volume `[H', Y, X]`.
pub fn pooled_mask_grid(profile: Profile) -> [usize; 3] {
    match profile {
        Profile::Paper => [5, 300, 288],
        Profile::Upstream => [5, 304, 288],
    }
}

/// The pipeline graph of `step` in `profile` (`spec/trace.md`).
pub fn graph(profile: Profile, step: Step) -> Graph {
    let train = step == Step::Train;
    let upstream = profile == Profile::Upstream;
    let mut nodes = Vec::new();
    let cot = |v: &mut Vec<NodeInput>, tensor: &'static str, source: Source| {
        if train {
            v.push(input(tensor, source));
        }
    };

    // 1. Eq. 1.
    let mut v = vec![
        input("feat_left", Source::Cut("C1, left stereo feature")),
        input("feat_right", Source::Cut("C1, right stereo feature")),
        input("focal_baseline", Source::Data("f·L from the calibration")),
    ];
    cot(
        &mut v,
        "d_volume",
        Source::Cut("gradient of the cost aggregation's input"),
    );
    nodes.push(node("plane-sweep", "plane-sweep", profile, true, v));

    // 2. P_st.
    let mut v = vec![input("cost", Source::Cut("C3, low-resolution depth cost"))];
    cot(&mut v, "d_upsampled_cost", edge("depth-loss", "d_cost"));
    cot(
        &mut v,
        "d_depth_probability",
        if upstream {
            Source::ZeroLike("d_upsampled_cost")
        } else {
            edge("voxel-resample", "d_depth_probability")
        },
    );
    nodes.push(node("prob-volume", "prob-volume", profile, true, v));

    // 3. Depth: the loss in training, the estimate and its metrics at inference.
    if train {
        nodes.push(node(
            "depth-loss",
            "depth-loss",
            profile,
            true,
            vec![
                input("cost", edge("prob-volume", "upsampled_cost")),
                input("depth_gt", Source::Data("LiDAR depth map")),
                input("d_loss", Source::LossGradient("L_depth")),
            ],
        ));
    } else {
        nodes.push(node(
            "depth-estimate",
            "depth-estimate",
            profile,
            true,
            vec![input("cost", edge("prob-volume", "upsampled_cost"))],
        ));
        nodes.push(node(
            "depth-metrics",
            "depth-metrics",
            profile,
            true,
            vec![
                input("depth_pred", edge("depth-estimate", "depth_local")),
                input("depth_gt", Source::Data("LiDAR depth map")),
                input("box_id", Source::Data("box index + 1 per pixel")),
            ],
        ));
    }

    // 4. Eq. 2.
    let mut v = vec![
        input("stereo_volume", Source::Cut("C2, aggregated cost volume")),
        input("semantic_feature", Source::Cut("C4, F_sem")),
        input(
            "depth_probability",
            edge("prob-volume", "depth_probability"),
        ),
        input("projection", Source::Data("camera projection")),
    ];
    cot(
        &mut v,
        "d_volume_3d",
        Source::Cut("gradient from the 3D convolution"),
    );
    nodes.push(node("voxel-resample", "voxel-resample", profile, true, v));

    // 5. F_BEV.
    let mut v = vec![input(
        "volume",
        Source::Cut("C6, the volume after the 3D convolution"),
    )];
    cot(
        &mut v,
        "d_bev",
        Source::Cut("gradient of the pooled volume: BEV backbone and volume imitation"),
    );
    nodes.push(node("bev", "bev", profile, true, v));

    if train {
        // 6, 7. Eq. 4's masks.
        nodes.push(node(
            "imitation-mask:bev",
            "imitation-mask",
            profile,
            true,
            vec![input("boxes", Source::Data("3D ground-truth boxes"))],
        ));
        let mut mask_volume = node(
            "imitation-mask:volume",
            "imitation-mask",
            profile,
            true,
            vec![input("boxes", Source::Data("3D ground-truth boxes"))],
        );
        mask_volume.default_params["grid"] = serde_json::json!(pooled_mask_grid(profile));
        nodes.push(mask_volume);

        // 8. Eq. 4.
        let mut v = vec![
            input("stereo_bev", Source::Cut("C7, BEV backbone output")),
            input("weight_bev", Source::Cut("BEV adapter weight")),
            input("bias_bev", Source::Cut("BEV adapter bias")),
            input("lidar_bev", Source::Cut("C10, LiDAR BEV feature")),
            input("fg_mask_bev", edge("imitation-mask:bev", "fg_mask")),
        ];
        if upstream {
            v.push(input("scale_bev", Source::State("S1, BEV running scale")));
        }
        v.push(input(
            "stereo_volume",
            if upstream {
                Source::Edge {
                    node: "bev",
                    tensor: "bev",
                    transform: Transform::SplitChannels {
                        by_columns_of: "weight_volume",
                    },
                }
            } else {
                Source::Cut("pooled volume in the mask's layout")
            },
        ));
        v.push(input("weight_volume", Source::Cut("volume adapter weight")));
        v.push(input("bias_volume", Source::Cut("volume adapter bias")));
        v.push(input(
            "lidar_volume",
            Source::Cut("C10, LiDAR volume feature"),
        ));
        v.push(input(
            "fg_mask_volume",
            edge("imitation-mask:volume", "fg_mask"),
        ));
        if upstream {
            v.push(input(
                "scale_volume",
                Source::State("S1, volume running scale"),
            ));
        }
        v.push(input("d_loss", Source::LossGradient("L_im_bev")));
        nodes.push(node("imitation", "imitation", profile, true, v));

        // 9, 10. The upstream running scale.
        if upstream {
            for (name, pair, mask) in [
                ("imitation-scale-update:bev", "bev", "imitation-mask:bev"),
                (
                    "imitation-scale-update:volume",
                    "volume",
                    "imitation-mask:volume",
                ),
            ] {
                let (scale, lidar) = match pair {
                    "bev" => ("scale_bev", "lidar_bev"),
                    _ => ("scale_volume", "lidar_volume"),
                };
                nodes.push(node(
                    name,
                    "imitation-scale-update",
                    profile,
                    true,
                    vec![
                        input("scale", edge("imitation", scale)),
                        input("lidar", edge("imitation", lidar)),
                        input("fg_mask", edge(mask, "fg_mask")),
                    ],
                ));
            }
        }
    }

    // 11. The 3D anchors.
    nodes.push(node("anchors", "anchors", profile, false, vec![]));

    if train {
        // 12, 13. Target assignment and L_det.
        nodes.push(node(
            "target-assign",
            "target-assign",
            profile,
            true,
            vec![
                input("anchors", edge("anchors", "anchors")),
                input("gt_boxes", Source::Data("3D ground-truth boxes")),
                input("gt_classes", Source::Data("their classes")),
            ],
        ));
        nodes.push(node(
            "det-loss",
            "det-loss",
            profile,
            true,
            vec![
                input("cls_logits", Source::Cut("C8, 3D head class logits")),
                input("box_codes", Source::Cut("C8, 3D head box codes")),
                input("dir_logits", Source::Cut("C8, 3D head direction logits")),
                input("anchors", edge("anchors", "anchors")),
                input("labels", edge("target-assign", "labels")),
                input("box_targets", edge("target-assign", "box_targets")),
                input("d_l_cls", Source::LossGradient("L_cls")),
                input("d_l_reg_l1", Source::LossGradient("L_reg_l1")),
                input("d_l_reg_iou", Source::LossGradient("L_reg_iou")),
                input("d_l_dir", Source::LossGradient("L_dir")),
                input("d_l_det", Source::ZeroLike("d_l_cls")),
            ],
        ));

        // 14-17. The 2D head.
        nodes.push(node(
            "targets-2d",
            "targets-2d",
            profile,
            false,
            vec![
                input("gt_boxes", Source::Data("3D ground truth of the sample")),
                input(
                    "projection",
                    Source::Data("camera projection of the sample"),
                ),
            ],
        ));
        nodes.push(node("anchors-2d", "anchors-2d", profile, false, vec![]));
        nodes.push(node(
            "assign-2d",
            "assign-2d",
            profile,
            false,
            vec![
                input("anchors", edge("anchors-2d", "anchors")),
                input("num_level_anchors", edge("anchors-2d", "num_level_anchors")),
                input("gt_boxes_2d", edge("targets-2d", "boxes_2d")),
                input("gt_centers_2d", edge("targets-2d", "centers_2d")),
                input(
                    "gt_labels",
                    Source::Data("class 0..K-1 of each ground truth"),
                ),
            ],
        ));
        nodes.push(node(
            "loss-2d",
            "loss-2d",
            profile,
            false,
            vec![
                input("cls_logits", Source::Cut("C9, 2D head class logits")),
                input("box_deltas", Source::Cut("C9, 2D head box deltas")),
                input(
                    "centerness_logits",
                    Source::Cut("C9, 2D head centerness logits"),
                ),
                input("anchors", edge("anchors-2d", "anchors")),
                input("gt_boxes_2d", edge("targets-2d", "boxes_2d")),
                input("labels", edge("assign-2d", "labels")),
                input("assigned_gt", edge("assign-2d", "assigned_gt")),
                input("d_loss_cls", Source::LossGradient("L_2d_cls")),
                input("d_loss_bbox", Source::LossGradient("L_2d_bbox")),
                input("d_loss_centerness", Source::LossGradient("L_2d_centerness")),
                input("d_loss_2d", Source::ZeroLike("d_loss_cls")),
            ],
        ));

        // 18. Eq. 5.
        nodes.push(node(
            "total-loss",
            "total-loss",
            profile,
            false,
            vec![
                input("L_depth", edge("depth-loss", "loss")),
                input("L_cls", edge("det-loss", "l_cls")),
                input("L_reg_l1", edge("det-loss", "l_reg_l1")),
                input("L_reg_iou", edge("det-loss", "l_reg_iou")),
                input("L_dir", edge("det-loss", "l_dir")),
                input("L_im_bev", edge("imitation", "loss_bev")),
                input("L_im_volume", edge("imitation", "loss_volume")),
                input("L_2d_cls", edge("loss-2d", "loss_cls")),
                input("L_2d_bbox", edge("loss-2d", "loss_bbox")),
                input("L_2d_centerness", edge("loss-2d", "loss_centerness")),
                input("d_L", Source::One),
            ],
        ));
    } else {
        // Inference: decode, NMS, KITTI evaluation.
        nodes.push(node(
            "decode-detections",
            "decode-detections",
            profile,
            false,
            vec![
                input(
                    "anchors",
                    Source::Edge {
                        node: "anchors",
                        tensor: "anchors",
                        transform: Transform::FlattenRows7,
                    },
                ),
                input("box_codes", Source::Cut("C8 of one sample, box codes")),
                input(
                    "dir_logits",
                    Source::Cut("C8 of one sample, direction logits"),
                ),
                input("cls_logits", Source::Cut("C8 of one sample, class logits")),
            ],
        ));
        nodes.push(node(
            "nms-bev",
            "nms-bev",
            profile,
            false,
            vec![
                input("boxes", edge("decode-detections", "boxes")),
                input("scores", edge("decode-detections", "scores")),
            ],
        ));
        nodes.push(node(
            "kitti-eval",
            "kitti-eval",
            profile,
            false,
            vec![
                input("gt", Source::Data("ground-truth objects")),
                input(
                    "det",
                    Source::Cut("kept boxes converted to KITTI rows (not an op)"),
                ),
            ],
        ));
    }
    Graph {
        profile,
        step,
        nodes,
    }
}

/// Checks that every node of `g` names tensors its op has, with the roles the graph
/// gives them, and that every edge points at an earlier-or-later node of the graph and a
/// tensor of its op (used by the tests; an error names the node and the tensor).
pub fn validate(g: &Graph) -> Result<()> {
    for n in &g.nodes {
        for i in &n.inputs {
            let role = n.role_of(i.tensor).ok_or_else(|| {
                Error::param(
                    n.name,
                    format!("op `{}` has no tensor `{}`", n.op.name(), i.tensor),
                )
            })?;
            if !matches!(
                role,
                Role::Input | Role::NonDifferentiableInput | Role::Cotangent
            ) {
                return Err(Error::param(
                    n.name,
                    format!("`{}` is not an input of `{}`", i.tensor, n.op.name()),
                ));
            }
            if let Source::Edge { node, tensor, .. } = i.source {
                let src = g.node(node).ok_or_else(|| {
                    Error::param(n.name, format!("edge from unknown node `{node}`"))
                })?;
                if src.role_of(tensor).is_none() {
                    return Err(Error::param(
                        n.name,
                        format!(
                            "edge from `{node}/{tensor}`: op `{}` has no such tensor",
                            src.op.name()
                        ),
                    ));
                }
            }
            if let Source::ZeroLike(like) = i.source {
                if n.input(like).is_none() {
                    return Err(Error::param(
                        n.name,
                        format!("zero like unknown input `{like}`"),
                    ));
                }
            }
        }
    }
    Ok(())
}
