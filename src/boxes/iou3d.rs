//! Rotated 3D IoU with its exact gradient — the `IoU_3d` of supplementary Eq. S2; spec page
//! `spec/iou3d.md`.
//!
//! ```text
//! IoU_3d(a, b) = I / U,   I = A_bev(a ∩ b) · h(a ∩ b),   U = V_a + V_b − I
//! A_bev(a ∩ b)  area of the intersection of the two BEV rectangles (convex clipping + shoelace)
//! h(a ∩ b)      = max(0, min(top_a, top_b) − max(bottom_a, bottom_b))
//! V = dx · dy · dz
//! ```
//!
//! The upstream profile divides by `max(U, 1e-6)` (xy-guo/LIGA-Stereo@aee3731,
//! `liga/ops/iou3d_nms/iou3d_nms_utils.py`, `BoxesIou3dDifferentiableFunction.call_func`);
//! the paper profile divides by `U`. Neither profile reproduces the upstream overlap
//! kernel's 1 cm corner margin (`spec/iou3d.md`, "The upstream margin").
//!
//! **Algorithm.** Box `a`'s BEV rectangle is clipped by the four half-planes of box `b`
//! (Sutherland–Hodgman, in the order of `b`'s edges, closed half-planes) in coordinates
//! relative to `a`'s centre. Every vertex of the result keeps its *provenance*: a corner of
//! `a`, a corner of `b`, or the crossing of edge `i` of `a` with edge `j` of `b`; its
//! position is always recomputed from the original corners (never from earlier clipped
//! vertices), and the signed distance of a vertex to a line it lies on by construction is
//! exactly 0. The gradient runs backward through the shoelace formula, the crossings
//! (line–line intersections) and the corners to the seven box parameters of both boxes.
//!
//! Box corners and edges: see [`crate::boxes::Box3d::bev_corners`] (edge `k` runs from
//! corner `k` to corner `k + 1 mod 4`, counter-clockwise).

pub mod cases;
pub mod op;

use serde::{Deserialize, Serialize};

use crate::boxes::Box3d;
use crate::profile::Profile;
use crate::{Error, Result};

/// Upstream's union floor: `torch.clamp(vol_a + vol_b − overlaps_3d, min=1e-6)`
/// (`liga/ops/iou3d_nms/iou3d_nms_utils.py`, `boxes_iou3d_gpu` and
/// `BoxesIou3dDifferentiableFunction.call_func`).
pub const UPSTREAM_UNION_FLOOR: f64 = 1e-6;

/// The upstream overlap kernel's corner margin in metres (`MARGIN = 1e-2` in
/// `check_in_box2d`, `liga/ops/iou3d_nms/src/iou3d_cpu.cpp` and `iou3d_nms_kernel.cu`).
/// The oracle never uses it to compute an IoU; it is used only by
/// [`upstream_margin_affects`] to flag cases where a faithful port would disagree.
pub const UPSTREAM_CORNER_MARGIN: f64 = 1e-2;

/// How far outside a box a corner must be for [`upstream_margin_affects`] to count it:
/// 1e-6 m, about one float32 ulp of a coordinate of 10 m (upstream's kernel cannot
/// resolve less), far above f64 rounding of the corners and far below the margin.
pub const MARGIN_FLAG_SLACK: f64 = 1e-6;

/// Parameters of the IoU.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Iou3dParams {
    /// The profile these values were taken from (provenance only).
    pub profile: Profile,
    /// The union is replaced by `max(U, union_floor)`; `0` means no floor (`U > 0`
    /// always holds for valid boxes).
    pub union_floor: f64,
}

impl Iou3dParams {
    /// Paper: `IoU = I / U` (no floor). Upstream: `I / max(U, 1e-6)`.
    pub fn for_profile(profile: Profile) -> Self {
        match profile {
            Profile::Paper => Iou3dParams {
                profile,
                union_floor: 0.0,
            },
            Profile::Upstream => Iou3dParams {
                profile,
                union_floor: UPSTREAM_UNION_FLOOR,
            },
        }
    }

    /// Checks every field.
    pub fn validate(&self) -> Result<()> {
        if !(self.union_floor.is_finite() && self.union_floor >= 0.0) {
            return Err(Error::param(
                "union_floor",
                format!("must be finite and >= 0, got {}", self.union_floor),
            ));
        }
        Ok(())
    }
}

/// Gradient of a scalar with respect to the seven parameters of one box, in the order of
/// [`crate::boxes::BOX_FIELDS`].
pub type BoxGrad = [f64; 7];

/// Where a vertex of the clipped polygon comes from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Vertex {
    /// Corner `k` of box `a`.
    CornerA(usize),
    /// Corner `k` of box `b`.
    CornerB(usize),
    /// The crossing of edge `i` of `a` with edge `j` of `b`.
    Cross(usize, usize),
}

/// A line of the clipping: an edge of `a` or of `b`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Line {
    A(usize),
    B(usize),
}

/// The BEV intersection polygon with provenance, counter-clockwise.
#[derive(Clone, Debug, PartialEq)]
pub struct Clipped {
    /// Vertices in order.
    pub vertices: Vec<Vertex>,
    /// Positions relative to `a`'s centre, same order.
    pub points: Vec<[f64; 2]>,
    /// True if some vertex lay exactly on a clipping line that it is not on by
    /// construction (a vertex on an edge, coincident edges, touching rectangles): the
    /// overlap is not differentiable there and the gradient is one of its one-sided pieces.
    pub degenerate: bool,
}

/// The corners of both boxes relative to `a`'s centre.
struct Frame {
    ca: [[f64; 2]; 4],
    cb: [[f64; 2]; 4],
}

fn rel_corners(b: &Box3d, ox: f64, oy: f64) -> [[f64; 2]; 4] {
    let (s, c) = (libm::sin(b.heading), libm::cos(b.heading));
    let (hx, hy) = (b.dx / 2.0, b.dy / 2.0);
    let (cx, cy) = (b.x - ox, b.y - oy);
    let local = [[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy]];
    local.map(|[u, v]| [cx + (u * c - v * s), cy + (u * s + v * c)])
}

impl Frame {
    fn new(a: &Box3d, b: &Box3d) -> Self {
        Frame {
            ca: rel_corners(a, a.x, a.y),
            cb: rel_corners(b, a.x, a.y),
        }
    }

    fn point(&self, v: Vertex) -> [f64; 2] {
        match v {
            Vertex::CornerA(k) => self.ca[k],
            Vertex::CornerB(k) => self.cb[k],
            Vertex::Cross(i, j) => {
                let (p, p2) = (self.ca[i], self.ca[(i + 1) % 4]);
                let (q, q2) = (self.cb[j], self.cb[(j + 1) % 4]);
                let ea = sub(p2, p);
                let eb = sub(q2, q);
                let t = cross(sub(q, p), eb) / cross(ea, eb);
                [p[0] + t * ea[0], p[1] + t * ea[1]]
            }
        }
    }

    /// Signed distance (times the edge length) of vertex `v` to edge `j` of `b`:
    /// positive inside. Exactly 0 when `v` lies on that line by construction.
    fn side(&self, v: Vertex, pos: [f64; 2], j: usize) -> (f64, bool) {
        let on_line = match v {
            Vertex::CornerB(k) => k == j || k == (j + 1) % 4,
            Vertex::Cross(_, jj) => jj == j,
            Vertex::CornerA(_) => false,
        };
        if on_line {
            return (0.0, true);
        }
        let (q, q2) = (self.cb[j], self.cb[(j + 1) % 4]);
        (cross(sub(q2, q), sub(pos, q)), false)
    }
}

fn sub(p: [f64; 2], q: [f64; 2]) -> [f64; 2] {
    [p[0] - q[0], p[1] - q[1]]
}

fn cross(u: [f64; 2], v: [f64; 2]) -> f64 {
    u[0] * v[1] - u[1] * v[0]
}

/// The vertex where the polygon edge lying on `line` crosses edge `j` of `b`.
fn crossing(line: Line, j: usize) -> Vertex {
    match line {
        Line::A(i) => Vertex::Cross(i, j),
        // Two edges of `b` meet only at a shared corner (opposite edges are parallel and
        // never straddle each other).
        Line::B(jj) => {
            if (jj + 1) % 4 == j {
                Vertex::CornerB(j)
            } else {
                Vertex::CornerB(jj)
            }
        }
    }
}

/// Clips `a`'s BEV rectangle by `b`'s (closed half-planes) and returns the intersection
/// polygon with the provenance of each vertex. An empty `vertices` means no overlap.
pub fn clip_bev(a: &Box3d, b: &Box3d) -> Clipped {
    let frame = Frame::new(a, b);
    // (vertex, line of the edge leaving it)
    let mut poly: Vec<(Vertex, Line)> = (0..4).map(|k| (Vertex::CornerA(k), Line::A(k))).collect();
    let mut degenerate = false;
    for j in 0..4 {
        if poly.is_empty() {
            break;
        }
        let pos: Vec<[f64; 2]> = poly.iter().map(|&(v, _)| frame.point(v)).collect();
        let sides: Vec<f64> = poly
            .iter()
            .zip(&pos)
            .map(|(&(v, _), &p)| {
                let (s, by_construction) = frame.side(v, p, j);
                if s == 0.0 && !by_construction {
                    degenerate = true;
                }
                s
            })
            .collect();
        let n = poly.len();
        let mut out: Vec<(Vertex, Line)> = Vec::with_capacity(n + 2);
        for k in 0..n {
            let (v, line) = poly[k];
            let (s_p, s_q) = (sides[k], sides[(k + 1) % n]);
            if s_p >= 0.0 {
                // Kept; if it sits on the clip line and the polygon leaves the half-plane
                // next, the boundary now follows edge j of b.
                let out_line = if s_p == 0.0 && s_q < 0.0 {
                    Line::B(j)
                } else {
                    line
                };
                out.push((v, out_line));
            }
            if s_p > 0.0 && s_q < 0.0 {
                out.push((crossing(line, j), Line::B(j)));
            } else if s_p < 0.0 && s_q > 0.0 {
                out.push((crossing(line, j), line));
            }
        }
        poly = out;
    }
    // Fewer than three vertices enclose no area (touching at a point or along an edge).
    if poly.len() < 3 {
        poly.clear();
    }
    let vertices: Vec<Vertex> = poly.iter().map(|&(v, _)| v).collect();
    let points = vertices.iter().map(|&v| frame.point(v)).collect();
    Clipped {
        vertices,
        points,
        degenerate,
    }
}

fn shoelace(points: &[[f64; 2]]) -> f64 {
    let n = points.len();
    let mut twice = 0.0;
    for k in 0..n {
        twice += cross(points[k], points[(k + 1) % n]);
    }
    twice / 2.0
}

/// Which piece of the BEV overlap was used.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum AreaPiece {
    /// The clipped polygon is exactly `a`'s rectangle: area `dx_a · dy_a`.
    InsideB,
    /// The clipped polygon is exactly `b`'s rectangle: area `dx_b · dy_b`.
    ContainsB,
    /// The shoelace area of the clipped polygon.
    Polygon,
}

/// The BEV overlap area of two boxes (heights ignored), with the piece it came from.
fn bev_overlap_detail(a: &Box3d, b: &Box3d) -> (f64, AreaPiece, Clipped) {
    let clipped = clip_bev(a, b);
    let all = |f: fn(usize) -> Vertex| {
        clipped.vertices.len() == 4 && (0..4).all(|k| clipped.vertices.contains(&f(k)))
    };
    let area_a = a.dx * a.dy;
    let area_b = b.dx * b.dy;
    if all(Vertex::CornerA) {
        return (area_a, AreaPiece::InsideB, clipped);
    }
    if all(Vertex::CornerB) {
        return (area_b, AreaPiece::ContainsB, clipped);
    }
    // Rounding can never lift the overlap above the smaller rectangle.
    let area = shoelace(&clipped.points).max(0.0).min(area_a).min(area_b);
    (area, AreaPiece::Polygon, clipped)
}

/// The BEV overlap area of two boxes (heights ignored).
///
/// ```
/// use liga_ref::boxes::Box3d;
/// use liga_ref::iou3d::bev_overlap;
/// let a = Box3d::from_array([0.0, 0.0, 0.0, 2.0, 2.0, 1.0, 0.0]);
/// let b = Box3d::from_array([1.0, 0.0, 0.0, 2.0, 2.0, 1.0, 0.0]);
/// assert!((bev_overlap(&a, &b) - 2.0).abs() < 1e-15);
/// ```
pub fn bev_overlap(a: &Box3d, b: &Box3d) -> f64 {
    bev_overlap_detail(a, b).0
}

/// Which face bounds the vertical overlap (ties go to `a`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum HeightPiece {
    /// `a`'s z-extent lies inside `b`'s: `h = dz_a`.
    InsideB,
    /// `b`'s z-extent lies inside `a`'s: `h = dz_b`.
    ContainsB,
    /// Partial overlap `top − bottom`, with which box gives the top and the bottom.
    Partial { top_a: bool, bottom_a: bool },
    /// No vertical overlap (`h = 0`, including touching faces).
    Empty,
}

fn height_overlap(a: &Box3d, b: &Box3d) -> (f64, HeightPiece, bool) {
    let (ta, ba, tb, bb) = (a.z_top(), a.z_bottom(), b.z_top(), b.z_bottom());
    let tie = ta == tb || ba == bb || ta == bb || tb == ba;
    if ba >= bb && ta <= tb {
        return (a.dz, HeightPiece::InsideB, tie);
    }
    // Strict: at a tie the face of a bounds the overlap (the convention of the spec).
    if bb > ba && tb < ta {
        return (b.dz, HeightPiece::ContainsB, tie);
    }
    let top_a = ta <= tb;
    let bottom_a = ba >= bb;
    let h = (if top_a { ta } else { tb }) - (if bottom_a { ba } else { bb });
    // Rounding of the difference can never lift the overlap above either height.
    let h = h.min(a.dz).min(b.dz);
    if h <= 0.0 {
        (0.0, HeightPiece::Empty, tie)
    } else {
        (h, HeightPiece::Partial { top_a, bottom_a }, tie)
    }
}

/// The IoU of one pair with its intermediate values.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct IouDetail {
    /// `IoU_3d` in `[0, 1]`.
    pub iou: f64,
    /// BEV overlap area.
    pub bev_overlap: f64,
    /// Vertical overlap.
    pub height_overlap: f64,
    /// `U` before the floor.
    pub union: f64,
    /// True at a configuration where the IoU is not differentiable (a vertex exactly on an
    /// edge, coincident edges, touching rectangles, coinciding or touching z-faces) or
    /// where the union floor is active; the gradient returned there is the one described
    /// in `spec/iou3d.md`.
    pub nondifferentiable: bool,
}

/// `IoU_3d(a, b)` of one pair, with details. Boxes must be valid
/// ([`Box3d::validate`]); the public tensor ops check this.
pub fn iou_pair(params: &Iou3dParams, a: &Box3d, b: &Box3d) -> IouDetail {
    let (area, _, clipped) = bev_overlap_detail(a, b);
    let (h, _, tie) = height_overlap(a, b);
    let inter = area * h;
    let vol_a = a.dx * a.dy * a.dz;
    let vol_b = b.dx * b.dy * b.dz;
    let union = vol_a + vol_b - inter;
    let floored = union < params.union_floor;
    let denom = if floored { params.union_floor } else { union };
    // inter <= min(vol_a, vol_b) by construction; the final min only absorbs the last
    // rounding of the union (it acts at the level of one ulp).
    let iou = (inter / denom).min(1.0);
    IouDetail {
        iou,
        bev_overlap: area,
        height_overlap: h,
        union,
        nondifferentiable: clipped.degenerate || tie || floored,
    }
}

/// Backward of [`iou_pair`]: `d_iou · ∂IoU/∂a` and `d_iou · ∂IoU/∂b`, each in the order
/// `[x, y, z, dx, dy, dz, heading]`. At non-differentiable configurations this is the
/// gradient of the smooth piece selected by the forward pass (see `spec/iou3d.md`).
///
/// ```
/// use liga_ref::boxes::Box3d;
/// use liga_ref::iou3d::{iou_pair_backward, Iou3dParams};
/// use liga_ref::profile::Profile;
/// // Two 2 m cubes, b shifted by 1 m along x: IoU = 4/12; moving a towards b helps.
/// let a = Box3d::from_array([0.0, 0.0, 0.0, 2.0, 2.0, 2.0, 0.0]);
/// let b = Box3d::from_array([1.0, 0.0, 0.0, 2.0, 2.0, 2.0, 0.0]);
/// let (ga, gb) = iou_pair_backward(&Iou3dParams::for_profile(Profile::Paper), &a, &b, 1.0);
/// assert!(ga[0] > 0.0 && gb[0] < 0.0);
/// assert!((ga[0] + gb[0]).abs() < 1e-15); // translation invariance
/// ```
pub fn iou_pair_backward(
    params: &Iou3dParams,
    a: &Box3d,
    b: &Box3d,
    d_iou: f64,
) -> (BoxGrad, BoxGrad) {
    let (area, area_piece, clipped) = bev_overlap_detail(a, b);
    let (h, h_piece, _) = height_overlap(a, b);
    let inter = area * h;
    let vol_a = a.dx * a.dy * a.dz;
    let vol_b = b.dx * b.dy * b.dz;
    let union = vol_a + vol_b - inter;
    let mut ga = [0.0; 7];
    let mut gb = [0.0; 7];

    // iou = inter / denom, denom = union (or the floor, constant).
    let (d_inter, d_vol) = if union < params.union_floor {
        (d_iou / params.union_floor, 0.0)
    } else {
        // ∂(I/U)/∂I with U = Va + Vb − I: 1/U + I/U²;  ∂/∂V: −I/U².
        (
            d_iou * (1.0 / union + inter / (union * union)),
            -d_iou * inter / (union * union),
        )
    };
    // Volumes.
    ga[3] += d_vol * a.dy * a.dz;
    ga[4] += d_vol * a.dx * a.dz;
    ga[5] += d_vol * a.dx * a.dy;
    gb[3] += d_vol * b.dy * b.dz;
    gb[4] += d_vol * b.dx * b.dz;
    gb[5] += d_vol * b.dx * b.dy;

    // inter = area · h.
    let d_area = d_inter * h;
    let d_h = d_inter * area;

    // Height overlap.
    match h_piece {
        HeightPiece::InsideB => ga[5] += d_h,
        HeightPiece::ContainsB => gb[5] += d_h,
        HeightPiece::Empty => {}
        HeightPiece::Partial { top_a, bottom_a } => {
            // top = z + dz/2 of the chosen box; bottom = z − dz/2.
            let gt = if top_a { &mut ga } else { &mut gb };
            gt[2] += d_h;
            gt[5] += d_h / 2.0;
            let gbot = if bottom_a { &mut ga } else { &mut gb };
            gbot[2] -= d_h;
            gbot[5] += d_h / 2.0;
        }
    }

    // BEV area.
    if d_area != 0.0 {
        match area_piece {
            AreaPiece::InsideB => {
                ga[3] += d_area * a.dy;
                ga[4] += d_area * a.dx;
            }
            AreaPiece::ContainsB => {
                gb[3] += d_area * b.dy;
                gb[4] += d_area * b.dx;
            }
            AreaPiece::Polygon => {
                let shoe = shoelace(&clipped.points);
                // The clamps of bev_overlap_detail: pass the gradient only where the
                // shoelace value itself was used.
                if shoe > 0.0 && shoe == area {
                    polygon_backward(a, b, &clipped, d_area, &mut ga, &mut gb);
                } else if area == a.dx * a.dy && shoe > area {
                    ga[3] += d_area * a.dy;
                    ga[4] += d_area * a.dx;
                } else if area == b.dx * b.dy && shoe > area {
                    gb[3] += d_area * b.dy;
                    gb[4] += d_area * b.dx;
                }
            }
        }
    }
    (ga, gb)
}

/// Backward through the shoelace area, the crossings and the corners.
fn polygon_backward(
    a: &Box3d,
    b: &Box3d,
    clipped: &Clipped,
    d_area: f64,
    ga: &mut BoxGrad,
    gb: &mut BoxGrad,
) {
    let frame = Frame::new(a, b);
    let p = &clipped.points;
    let n = p.len();
    // Adjoints of the corners (relative positions; the area is translation invariant,
    // so these are also the adjoints of the absolute corner positions).
    let mut g_ca = [[0.0; 2]; 4];
    let mut g_cb = [[0.0; 2]; 4];
    for k in 0..n {
        let prev = p[(k + n - 1) % n];
        let next = p[(k + 1) % n];
        // area = ½ Σ cross(p_k, p_{k+1}):  ∂/∂p_k = ½ (next.y − prev.y, prev.x − next.x).
        let g = [
            d_area * 0.5 * (next[1] - prev[1]),
            d_area * 0.5 * (prev[0] - next[0]),
        ];
        match clipped.vertices[k] {
            Vertex::CornerA(c) => add(&mut g_ca[c], g),
            Vertex::CornerB(c) => add(&mut g_cb[c], g),
            Vertex::Cross(i, j) => {
                let (i2, j2) = ((i + 1) % 4, (j + 1) % 4);
                let (pa, pa2, qb, qb2) = (frame.ca[i], frame.ca[i2], frame.cb[j], frame.cb[j2]);
                let [g_pa, g_pa2, g_qb, g_qb2] = crossing_backward(pa, pa2, qb, qb2, g);
                add(&mut g_ca[i], g_pa);
                add(&mut g_ca[i2], g_pa2);
                add(&mut g_cb[j], g_qb);
                add(&mut g_cb[j2], g_qb2);
            }
        }
    }
    corners_backward(a, &g_ca, ga);
    corners_backward(b, &g_cb, gb);
}

fn add(acc: &mut [f64; 2], g: [f64; 2]) {
    acc[0] += g[0];
    acc[1] += g[1];
}

/// Backward of `X = p + t (p2 − p)`, `t = cross(q − p, e_b) / cross(e_a, e_b)`,
/// `e_a = p2 − p`, `e_b = q2 − q`: adjoints of `p, p2, q, q2` given `g = ∂L/∂X`.
fn crossing_backward(
    p: [f64; 2],
    p2: [f64; 2],
    q: [f64; 2],
    q2: [f64; 2],
    g: [f64; 2],
) -> [[f64; 2]; 4] {
    let ea = sub(p2, p);
    let eb = sub(q2, q);
    let w = sub(q, p);
    let num = cross(w, eb);
    let den = cross(ea, eb);
    let t = num / den;
    // X = p + t·ea.
    let mut g_p = g;
    let mut g_ea = [t * g[0], t * g[1]];
    let g_t = g[0] * ea[0] + g[1] * ea[1];
    let g_num = g_t / den;
    let g_den = -g_t * t / den;
    // cross(u, v) = u.x v.y − u.y v.x: ∂/∂u = (v.y, −v.x), ∂/∂v = (−u.y, u.x).
    let g_w = [g_num * eb[1], -g_num * eb[0]];
    let mut g_eb = [-g_num * w[1], g_num * w[0]];
    g_ea[0] += g_den * eb[1];
    g_ea[1] += -g_den * eb[0];
    g_eb[0] += -g_den * ea[1];
    g_eb[1] += g_den * ea[0];
    // w = q − p, ea = p2 − p, eb = q2 − q.
    let mut g_q = g_w;
    g_p[0] -= g_w[0] + g_ea[0];
    g_p[1] -= g_w[1] + g_ea[1];
    let g_p2 = g_ea;
    g_q[0] -= g_eb[0];
    g_q[1] -= g_eb[1];
    let g_q2 = g_eb;
    [g_p, g_p2, g_q, g_q2]
}

/// Backward of the corners `(x + u cos h − v sin h, y + u sin h + v cos h)`,
/// `u = ±dx/2`, `v = ±dy/2`, to `[x, y, ·, dx, dy, ·, heading]`.
fn corners_backward(bx: &Box3d, g_c: &[[f64; 2]; 4], g: &mut BoxGrad) {
    let (s, c) = (libm::sin(bx.heading), libm::cos(bx.heading));
    let (hx, hy) = (bx.dx / 2.0, bx.dy / 2.0);
    // Signs of (u, v) per corner, as in Box3d::bev_corners.
    let signs = [[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]];
    for k in 0..4 {
        let [gx, gy] = g_c[k];
        let [su, sv] = signs[k];
        let (u, v) = (su * hx, sv * hy);
        g[0] += gx;
        g[1] += gy;
        // ∂/∂dx = (su/2)(cos h, sin h);  ∂/∂dy = (sv/2)(−sin h, cos h).
        g[3] += 0.5 * su * (gx * c + gy * s);
        g[4] += 0.5 * sv * (-gx * s + gy * c);
        // ∂/∂h = (−u sin h − v cos h, u cos h − v sin h).
        g[6] += gx * (-u * s - v * c) + gy * (u * c - v * s);
    }
}

/// Pairwise IoU matrix `(N, M)`: `iou[i][j] = IoU_3d(boxes_a[i], boxes_b[j])`, row-major,
/// rows over `a`. Boxes are validated and named `boxes_a[i]` / `boxes_b[j]` in errors.
///
/// ```
/// use liga_ref::boxes::Box3d;
/// use liga_ref::iou3d::{iou_pairwise, Iou3dParams};
/// use liga_ref::profile::Profile;
/// let b = Box3d::from_array([5.0, 1.0, -1.0, 3.9, 1.6, 1.56, 0.7]);
/// let m = iou_pairwise(&Iou3dParams::for_profile(Profile::Paper), &[b], &[b]).unwrap();
/// assert_eq!(m[[0, 0]], 1.0);
/// ```
pub fn iou_pairwise(
    params: &Iou3dParams,
    boxes_a: &[Box3d],
    boxes_b: &[Box3d],
) -> Result<ndarray::Array2<f64>> {
    params.validate()?;
    validate_all("boxes_a", boxes_a)?;
    validate_all("boxes_b", boxes_b)?;
    let mut out = ndarray::Array2::zeros((boxes_a.len(), boxes_b.len()));
    for (i, a) in boxes_a.iter().enumerate() {
        for (j, b) in boxes_b.iter().enumerate() {
            out[[i, j]] = iou_pair(params, a, b).iou;
        }
    }
    Ok(out)
}

/// Backward of [`iou_pairwise`]: `d_iou` `(N, M)` gives `d_boxes_a` `(N, 7)` and
/// `d_boxes_b` `(M, 7)`, accumulated in the order `i` outer, `j` inner.
///
/// ```
/// use liga_ref::boxes::Box3d;
/// use liga_ref::iou3d::{iou_pairwise_backward, Iou3dParams};
/// use liga_ref::profile::Profile;
/// let a = Box3d::from_array([0.0, 0.0, 0.0, 2.0, 2.0, 2.0, 0.0]);
/// let far = Box3d::from_array([9.0, 0.0, 0.0, 2.0, 2.0, 2.0, 0.0]);
/// let d = ndarray::Array2::ones((1, 1));
/// let (da, db) = iou_pairwise_backward(&Iou3dParams::for_profile(Profile::Paper), &[a], &[far], d.view()).unwrap();
/// assert!(da.iter().chain(db.iter()).all(|&g| g == 0.0)); // disjoint: exactly 0
/// ```
pub fn iou_pairwise_backward(
    params: &Iou3dParams,
    boxes_a: &[Box3d],
    boxes_b: &[Box3d],
    d_iou: ndarray::ArrayView2<f64>,
) -> Result<(ndarray::Array2<f64>, ndarray::Array2<f64>)> {
    params.validate()?;
    validate_all("boxes_a", boxes_a)?;
    validate_all("boxes_b", boxes_b)?;
    if d_iou.shape() != [boxes_a.len(), boxes_b.len()] {
        return Err(Error::shape(
            "d_iou",
            format!("(N, M) = ({}, {})", boxes_a.len(), boxes_b.len()),
            d_iou.shape(),
        ));
    }
    crate::tensor::ensure_finite("d_iou", &d_iou)?;
    let mut da = ndarray::Array2::zeros((boxes_a.len(), 7));
    let mut db = ndarray::Array2::zeros((boxes_b.len(), 7));
    for (i, a) in boxes_a.iter().enumerate() {
        for (j, b) in boxes_b.iter().enumerate() {
            let (ga, gb) = iou_pair_backward(params, a, b, d_iou[[i, j]]);
            for k in 0..7 {
                da[[i, k]] += ga[k];
                db[[j, k]] += gb[k];
            }
        }
    }
    Ok((da, db))
}

/// Elementwise IoU `(N)`: `iou[i] = IoU_3d(boxes_a[i], boxes_b[i])`.
///
/// ```
/// use liga_ref::boxes::Box3d;
/// use liga_ref::iou3d::{iou_elementwise, Iou3dParams};
/// use liga_ref::profile::Profile;
/// let a = Box3d::from_array([0.0, 0.0, 0.0, 2.0, 2.0, 2.0, 0.0]);
/// let b = Box3d::from_array([1.0, 0.0, 0.0, 2.0, 2.0, 2.0, 0.0]);
/// let v = iou_elementwise(&Iou3dParams::for_profile(Profile::Upstream), &[a], &[b]).unwrap();
/// assert!((v[0] - 1.0 / 3.0).abs() < 1e-15);
/// ```
pub fn iou_elementwise(
    params: &Iou3dParams,
    boxes_a: &[Box3d],
    boxes_b: &[Box3d],
) -> Result<Vec<f64>> {
    params.validate()?;
    check_same_len(boxes_a, boxes_b)?;
    validate_all("boxes_a", boxes_a)?;
    validate_all("boxes_b", boxes_b)?;
    Ok(boxes_a
        .iter()
        .zip(boxes_b)
        .map(|(a, b)| iou_pair(params, a, b).iou)
        .collect())
}

/// Backward of [`iou_elementwise`]: `d_iou` `(N)` gives `d_boxes_a`, `d_boxes_b` `(N, 7)`.
///
/// ```
/// use liga_ref::boxes::Box3d;
/// use liga_ref::iou3d::{iou_elementwise_backward, Iou3dParams};
/// use liga_ref::profile::Profile;
/// let a = Box3d::from_array([0.0, 0.0, 0.0, 2.0, 2.0, 2.0, 0.3]);
/// let b = Box3d::from_array([0.5, 0.2, 0.4, 2.0, 1.5, 2.0, 0.9]);
/// let (da, _) = iou_elementwise_backward(&Iou3dParams::for_profile(Profile::Upstream), &[a], &[b], &[1.0]).unwrap();
/// assert_eq!(da.shape(), &[1, 7]);
/// ```
pub fn iou_elementwise_backward(
    params: &Iou3dParams,
    boxes_a: &[Box3d],
    boxes_b: &[Box3d],
    d_iou: &[f64],
) -> Result<(ndarray::Array2<f64>, ndarray::Array2<f64>)> {
    params.validate()?;
    check_same_len(boxes_a, boxes_b)?;
    validate_all("boxes_a", boxes_a)?;
    validate_all("boxes_b", boxes_b)?;
    if d_iou.len() != boxes_a.len() {
        return Err(Error::shape(
            "d_iou",
            format!("(N) = ({})", boxes_a.len()),
            &[d_iou.len()],
        ));
    }
    for (i, &g) in d_iou.iter().enumerate() {
        if !g.is_finite() {
            return Err(Error::NonFinite {
                tensor: "d_iou".into(),
                index: vec![i],
                value: g,
            });
        }
    }
    let n = boxes_a.len();
    let mut da = ndarray::Array2::zeros((n, 7));
    let mut db = ndarray::Array2::zeros((n, 7));
    for i in 0..n {
        let (ga, gb) = iou_pair_backward(params, &boxes_a[i], &boxes_b[i], d_iou[i]);
        for k in 0..7 {
            da[[i, k]] = ga[k];
            db[[i, k]] = gb[k];
        }
    }
    Ok((da, db))
}

fn validate_all(name: &str, boxes: &[Box3d]) -> Result<()> {
    for (i, b) in boxes.iter().enumerate() {
        b.validate(&format!("{name}[{i}]"))?;
    }
    Ok(())
}

fn check_same_len(a: &[Box3d], b: &[Box3d]) -> Result<()> {
    if a.len() != b.len() {
        return Err(Error::shape(
            "boxes_b",
            format!("(N, 7) with N = {} (the length of boxes_a)", a.len()),
            &[b.len(), 7],
        ));
    }
    Ok(())
}

/// Whether a faithful port of the upstream overlap kernel would see a different polygon
/// than the truth because of its 1 cm corner margin: some corner of one box lies outside
/// the other's closed rectangle but strictly within `UPSTREAM_CORNER_MARGIN` of it in
/// that box's local coordinates (`|u| < dx/2 + m` and `|v| < dy/2 + m`). Such a corner
/// is added to the upstream polygon although it is not a vertex of the intersection.
/// Corners outside by at most [`MARGIN_FLAG_SLACK`] do not count: there the margin's
/// extra point coincides with a true vertex to within float32 resolution. Evaluated in f64 (upstream runs in float32, so cases within float32 rounding
/// of the band's edges may go either way).
pub fn upstream_margin_affects(a: &Box3d, b: &Box3d) -> bool {
    let m = UPSTREAM_CORNER_MARGIN;
    let in_band = |outer: &Box3d, inner: &Box3d| {
        inner.bev_corners().iter().any(|p| {
            let (u, v) = outer.bev_local(p[0], p[1]);
            let outside_by = (u.abs() - outer.dx / 2.0).max(v.abs() - outer.dy / 2.0);
            let in_margin = u.abs() < outer.dx / 2.0 + m && v.abs() < outer.dy / 2.0 + m;
            in_margin && outside_by > MARGIN_FLAG_SLACK
        })
    };
    in_band(a, b) || in_band(b, a)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn bx(a: [f64; 7]) -> Box3d {
        Box3d::from_array(a)
    }

    #[test]
    fn identical_is_exactly_one() {
        let p = Iou3dParams::for_profile(Profile::Paper);
        for h in [0.0, 0.3, 1.0, -2.9, 3.1, 100.0] {
            let b = bx([12.3, -4.5, -0.7, 3.9, 1.6, 1.56, h]);
            let d = iou_pair(&p, &b, &b);
            assert_eq!(d.iou, 1.0, "heading {h}");
            assert!(d.nondifferentiable);
        }
    }

    #[test]
    fn axis_aligned_values() {
        let p = Iou3dParams::for_profile(Profile::Paper);
        let a = bx([0.0, 0.0, 0.0, 2.0, 2.0, 2.0, 0.0]);
        let b = bx([1.0, 1.0, 0.0, 2.0, 2.0, 2.0, 0.0]);
        let d = iou_pair(&p, &a, &b);
        assert!((d.bev_overlap - 1.0).abs() < 1e-15);
        assert!((d.iou - 2.0 / 14.0).abs() < 1e-15);
        let far = bx([5.0, 0.0, 0.0, 2.0, 2.0, 2.0, 0.0]);
        assert_eq!(iou_pair(&p, &a, &far).iou, 0.0);
    }

    #[test]
    fn square_rotated_45_inside_circle() {
        // Unit-half-width square and the same square rotated 45°: overlap is the regular
        // octagon of area 8 (√2 − 1) · 1² ... for half-width 1: 8(√2 − 1).
        let a = bx([0.0, 0.0, 0.0, 2.0, 2.0, 1.0, 0.0]);
        let b = bx([0.0, 0.0, 0.0, 2.0, 2.0, 1.0, core::f64::consts::FRAC_PI_4]);
        let area = bev_overlap(&a, &b);
        let want = 8.0 * (core::f64::consts::SQRT_2 - 1.0);
        assert!((area - want).abs() < 1e-14, "{area} vs {want}");
    }

    #[test]
    fn errors_name_the_box() {
        let p = Iou3dParams::for_profile(Profile::Paper);
        let good = bx([0.0, 0.0, 0.0, 2.0, 2.0, 2.0, 0.0]);
        let bad = bx([0.0, 0.0, 0.0, 2.0, -2.0, 2.0, 0.0]);
        let e = iou_pairwise(&p, &[good], &[good, bad])
            .unwrap_err()
            .to_string();
        assert!(e.contains("boxes_b[1].dy"), "{e}");
        assert!(iou_elementwise(&p, &[good], &[good, good]).is_err());
    }
}
