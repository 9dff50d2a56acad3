//! Rotated 3D IoU with its exact gradient — the `IoU_3d` of supplementary Eq. S2; spec page
//! `spec/iou3d.md`.
//!
//! ```text
//! IoU_3d(a, b) = I / U,   I = A_bev(a ∩ b) · h(a ∩ b),   U = V_a + V_b − I
//! A_bev(a ∩ b)  area of the intersection of the two BEV rectangles
//! h(a ∩ b)      = max(0, min(top_a, top_b) − max(bottom_a, bottom_b))
//! V = dx · dy · dz
//! ```
//!
//! The upstream profile divides by `max(U, 1e-6)` (xy-guo/LIGA-Stereo@aee3731,
//! `liga/ops/iou3d_nms/iou3d_nms_utils.py`, `BoxesIou3dDifferentiableFunction.call_func`);
//! the paper profile divides by `U`. Neither profile reproduces the upstream overlap
//! kernel's 1 cm corner margin (`spec/iou3d.md`, "The upstream margin").
//!
//! **Decisions, then values.** Which piece of the piecewise-smooth IoU a pair is on (which
//! face bounds the overlap, which vertices the BEV polygon has) is decided on the exact
//! real rectangles of the f64 parameters (the private module `exact`); values and gradients are then
//! evaluated in f64 on that piece. Two BEV paths:
//!
//! * **equal headings** (`h_a == h_b`, the only case in which edges can coincide, corners
//!   can lie on edges or rectangles can touch): the overlap is the product of two interval
//!   overlaps in the common frame, decided exactly; ties go to `a`;
//! * **different headings**: `a`'s rectangle is clipped by the four half-planes of `b`
//!   (Sutherland–Hodgman, in `b`'s edge order) in coordinates relative to `a`'s centre; no
//!   vertex can lie exactly on a line, and each side test is certified by a forward error
//!   bound.
//!
//! Every vertex of the polygon keeps its *provenance* — a corner of `a`, a corner of `b`,
//! or the crossing of edge `i` of `a` with edge `j` of `b` — and its position is always
//! recomputed from the original corners. The gradient runs backward through the shoelace
//! formula, the crossings (line–line intersections) and the corners to the seven box
//! parameters of both boxes. A pair whose decisions f64 cannot certify, or whose polygon
//! has a crossing of nearly parallel edges, is reported as ill-conditioned
//! ([`IouDetail::ill_conditioned`]).
//!
//! Box corners and edges: see [`crate::boxes::Box3d::bev_corners`] (edge `k` runs from
//! corner `k` to corner `k + 1 mod 4`, counter-clockwise).

pub mod cases;
pub mod exact;
pub mod f32_model;
pub mod op;

use core::cmp::Ordering;

use serde::{Deserialize, Serialize};

use self::exact::{has_kink, Axis, Sign, UNIT_ROUNDOFF};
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

/// The largest crossing condition `κ = |e_a|₁ |e_b|₁ / |e_a × e_b|` (about `1/sin θ` for
/// edges at angle `θ`) of a polygon whose gradient the oracle promises. Beyond it the f64
/// gradient error, about `0.3 · 2^-53 · κ` relative (measured: 3.4e-8 at `θ = 1e-9`), can
/// exceed the fixtures' gradient tolerance (`atol 1e-11`, `rtol 1e-9`); 1e4 keeps it below
/// 1e-12.
pub const MAX_CROSSING_CONDITION: f64 = 1e4;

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
                format!("must be finite and >= 0, got {:?}", self.union_floor),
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
    /// True if, exactly, an edge end point of one rectangle lies on an edge line of the
    /// other (coincident or collinear edges, a corner on an edge, touching rectangles):
    /// possible only for equal headings (`spec/iou3d.md`, "Decisions").
    pub degenerate: bool,
}

/// A box with the values every pair reuses: `sin h`, `cos h` (`libm`) and the
/// [`circumradius_bound`]. Computing them once per box (the pairwise matrix) gives the
/// same bits as computing them per pair.
#[derive(Clone, Copy)]
struct Prepared {
    b: Box3d,
    s: f64,
    c: f64,
    r: f64,
}

impl Prepared {
    fn new(b: &Box3d) -> Self {
        Prepared {
            b: *b,
            s: libm::sin(b.heading),
            c: libm::cos(b.heading),
            r: circumradius_bound(b),
        }
    }
}

/// The corners of both boxes relative to `a`'s centre.
struct Frame {
    ca: [[f64; 2]; 4],
    cb: [[f64; 2]; 4],
}

fn rel_corners(p: &Prepared, ox: f64, oy: f64) -> [[f64; 2]; 4] {
    let (b, s, c) = (&p.b, p.s, p.c);
    let (hx, hy) = (b.dx / 2.0, b.dy / 2.0);
    let (cx, cy) = (b.x - ox, b.y - oy);
    let local = [[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy]];
    local.map(|[u, v]| [cx + (u * c - v * s), cy + (u * s + v * c)])
}

impl Frame {
    fn new(a: &Prepared, b: &Prepared) -> Self {
        Frame {
            ca: rel_corners(a, a.b.x, a.b.y),
            cb: rel_corners(b, a.b.x, a.b.y),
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

    /// `κ = |e_a|₁ |e_b|₁ / |e_a × e_b|` of a crossing (0 for a corner).
    fn condition(&self, v: Vertex) -> f64 {
        match v {
            Vertex::Cross(i, j) => {
                let ea = sub(self.ca[(i + 1) % 4], self.ca[i]);
                let eb = sub(self.cb[(j + 1) % 4], self.cb[j]);
                let norm1 = |e: [f64; 2]| e[0].abs() + e[1].abs();
                norm1(ea) * norm1(eb) / cross(ea, eb).abs()
            }
            _ => 0.0,
        }
    }

    /// Signed distance (times the edge length) of vertex `v` at `pos` to edge `j` of `b`,
    /// positive inside, and whether it is 0 by construction (`v` lies on that line).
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

/// At most 8 vertices: each of the four clips adds at most one to a convex polygon.
const MAX_VERTICES: usize = 8;

/// One vertex of a [`Poly`]: provenance, the line of the edge leaving it, its position
/// and its crossing condition (both computed once).
#[derive(Clone, Copy)]
struct PolyVertex {
    vertex: Vertex,
    line: Line,
    pos: [f64; 2],
    kappa: f64,
}

/// A small polygon with provenance, without allocation.
#[derive(Clone, Copy)]
struct Poly {
    v: [PolyVertex; MAX_VERTICES],
    n: usize,
}

impl Poly {
    fn empty() -> Self {
        Poly {
            v: [PolyVertex {
                vertex: Vertex::CornerA(0),
                line: Line::A(0),
                pos: [0.0; 2],
                kappa: 0.0,
            }; MAX_VERTICES],
            n: 0,
        }
    }

    fn push(&mut self, frame: &Frame, vertex: Vertex, line: Line) {
        self.v[self.n] = PolyVertex {
            vertex,
            line,
            pos: frame.point(vertex),
            kappa: frame.condition(vertex),
        };
        self.n += 1;
    }

    fn vertices(&self) -> &[PolyVertex] {
        &self.v[..self.n]
    }
}

/// The scale of the side tests' error bounds: an upper bound of every coordinate
/// magnitude relative to `a`'s centre.
fn frame_scale(a: &Box3d, b: &Box3d) -> f64 {
    (b.x - a.x).abs() + (b.y - a.y).abs() + (a.dx + a.dy).max(b.dx + b.dy)
}

/// Forward error bound of [`Frame::side`] for a vertex of crossing condition `kappa`.
///
/// Corners: `cx + (u c − v s)` with `cx = fl(x_b − x_a)` and `libm` sine and cosine
/// (within 1 ulp) has absolute error `<= 8 u L` (`u = 2^-53`, `L` = [`frame_scale`]);
/// a side `cross(q₂ − q, p − q)` of terms `<= 2L` then errs by `<= 170 u L²`. A crossing
/// moves by at most `(1 + κ)` times the line error, so its side errs by
/// `<= 170 u L² (1 + 2κ)`. The bound used, `512 u L² (1 + κ)`, is above both.
fn side_bound(scale: f64, kappa: f64) -> f64 {
    512.0 * UNIT_ROUNDOFF * scale * scale * (1.0 + kappa)
}

/// The clipping of [`clip_bev`] with the certification of every side test.
fn clip_general(a: &Box3d, b: &Box3d, frame: &Frame) -> (Poly, bool) {
    let scale = frame_scale(a, b);
    let mut poly = Poly::empty();
    for k in 0..4 {
        poly.push(frame, Vertex::CornerA(k), Line::A(k));
    }
    let mut certain = true;
    for j in 0..4 {
        if poly.n == 0 {
            break;
        }
        let mut sides = [0.0; MAX_VERTICES];
        for (k, pv) in poly.vertices().iter().enumerate() {
            let (s, by_construction) = frame.side(pv.vertex, pv.pos, j);
            if !by_construction && !Sign::bounded(s, side_bound(scale, pv.kappa)).certain {
                certain = false;
            }
            sides[k] = s;
        }
        let n = poly.n;
        let mut out = Poly::empty();
        for k in 0..n {
            let pv = poly.v[k];
            let (s_p, s_q) = (sides[k], sides[(k + 1) % n]);
            if s_p >= 0.0 {
                // Kept; if it sits on the clip line and the polygon leaves the half-plane
                // next, the boundary now follows edge j of b.
                let out_line = if s_p == 0.0 && s_q < 0.0 {
                    Line::B(j)
                } else {
                    pv.line
                };
                out.v[out.n] = PolyVertex {
                    line: out_line,
                    ..pv
                };
                out.n += 1;
            }
            if s_p > 0.0 && s_q < 0.0 {
                out.push(frame, crossing(pv.line, j), Line::B(j));
            } else if s_p < 0.0 && s_q > 0.0 {
                out.push(frame, crossing(pv.line, j), pv.line);
            }
        }
        poly = out;
    }
    // Fewer than three vertices enclose no area.
    if poly.n < 3 {
        poly.n = 0;
    }
    (poly, certain)
}

/// The two BEV axes of boxes with equal headings, in the common frame (`a` at the
/// origin): `u` along `e = (cos h, sin h)`, `v` along `e⊥`.
fn common_frame_axes(pa: &Prepared, pb: &Prepared) -> [Axis; 2] {
    let (a, b) = (&pa.b, &pb.b);
    if a.heading == 0.0 {
        // cos 0 = 1, sin 0 = 0 exactly: the offsets are x_b − x_a, y_b − y_a.
        return [
            Axis::exact(a.x, a.dx, b.x, b.dx),
            Axis::exact(a.y, a.dy, b.y, b.dy),
        ];
    }
    if a.x == b.x && a.y == b.y {
        // Coincident centres: δ = 0, the signs are those of ±dx_a ± dx_b.
        return [
            Axis::exact(0.0, a.dx, 0.0, b.dx),
            Axis::exact(0.0, a.dy, 0.0, b.dy),
        ];
    }
    // h ≠ 0 and Δ ≠ 0: δ + r is never 0 (module `exact`), read its sign from f64 with the
    // bound 16 u (|Δx| + |Δy| + ha + hb) (products, libm's 1-ulp sine and cosine and three
    // roundings, each <= 8 u of that sum).
    let (s, c) = (pa.s, pa.c);
    let (ddx, ddy) = (b.x - a.x, b.y - a.y);
    let du = ddx * c + ddy * s;
    let dv = -(ddx * s) + ddy * c;
    let bounded = |delta: f64, ha: f64, hb: f64| {
        let bound = 16.0 * UNIT_ROUNDOFF * (ddx.abs() + ddy.abs() + ha + hb);
        Axis::decide(move |sa, sb| Sign::bounded(delta + (sa * ha + sb * hb), bound))
    };
    [
        bounded(du, a.dx / 2.0, b.dx / 2.0),
        bounded(dv, a.dy / 2.0, b.dy / 2.0),
    ]
}

/// The rectangle of the common-frame decisions as a provenance polygon: corner `k` of the
/// overlap (`k` as in [`Box3d::bev_corners`]) lies on a `u` line (edge 3 at `u_lo`, edge 1
/// at `u_hi`) and a `v` line (edge 0 at `v_lo`, edge 2 at `v_hi`), each owned by `a` or `b`.
fn common_frame_polygon(frame: &Frame, u: &Axis, v: &Axis) -> Poly {
    let mut poly = Poly::empty();
    for k in 0..4 {
        let (u_edge, u_from_a) = if k == 1 || k == 2 {
            (1, u.top_a)
        } else {
            (3, u.bottom_a)
        };
        let (v_edge, v_from_a) = if k >= 2 {
            (2, v.top_a)
        } else {
            (0, v.bottom_a)
        };
        let vertex = match (u_from_a, v_from_a) {
            (true, true) => Vertex::CornerA(k),
            (false, false) => Vertex::CornerB(k),
            (true, false) => Vertex::Cross(u_edge, v_edge),
            (false, true) => Vertex::Cross(v_edge, u_edge),
        };
        poly.push(frame, vertex, Line::A(0));
    }
    poly
}

/// Which piece of the BEV overlap was used.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum AreaPiece {
    /// The overlap is exactly `a`'s rectangle: area `dx_a · dy_a`.
    InsideB,
    /// The overlap is exactly `b`'s rectangle: area `dx_b · dy_b`.
    ContainsB,
    /// Equal headings, partial overlap: `len_u · len_v` in the common frame.
    Rectangle,
    /// Different headings: the shoelace area of the clipped polygon.
    Polygon,
    /// No overlap (separated or touching).
    Empty,
}

/// Everything the forward pass decides and computes about the BEV overlap.
struct Bev {
    area: f64,
    piece: AreaPiece,
    poly: Poly,
    /// See [`Clipped::degenerate`].
    degenerate: bool,
    /// The factors of the kink rule (two axes for equal headings, one otherwise).
    factors: [Axis; 2],
    n_factors: usize,
    /// Every decision that matters was certified, and no crossing is ill-conditioned.
    well_conditioned: bool,
}

impl Bev {
    fn clipped(&self) -> Clipped {
        Clipped {
            vertices: self.poly.vertices().iter().map(|q| q.vertex).collect(),
            points: self.poly.vertices().iter().map(|q| q.pos).collect(),
            degenerate: self.degenerate,
        }
    }
}

/// The BEV factor of the kink rule for different headings: smooth, overlapping or not.
fn smooth_factor(overlapping: bool, certain: bool) -> Axis {
    Axis {
        top_a: true,
        bottom_a: true,
        arg: if overlapping {
            Ordering::Greater
        } else {
            Ordering::Less
        },
        tie: false,
        certain,
    }
}

fn bev_analysis(pa: &Prepared, pb: &Prepared) -> Bev {
    let (a, b) = (&pa.b, &pb.b);
    let frame = Frame::new(pa, pb);
    let area_a = a.dx * a.dy;
    let area_b = b.dx * b.dy;
    if a.heading == b.heading {
        let [u, v] = common_frame_axes(pa, pb);
        let separated =
            (u.arg == Ordering::Less && u.certain) || (v.arg == Ordering::Less && v.certain);
        let degenerate = u.tie || v.tie || u.arg == Ordering::Equal || v.arg == Ordering::Equal;
        let well_conditioned = separated || (u.certain && v.certain);
        if u.arg != Ordering::Greater || v.arg != Ordering::Greater {
            return Bev {
                area: 0.0,
                piece: AreaPiece::Empty,
                poly: Poly::empty(),
                degenerate,
                factors: [u, v],
                n_factors: 2,
                well_conditioned,
            };
        }
        let (piece, area) = if u.top_a && u.bottom_a && v.top_a && v.bottom_a {
            (AreaPiece::InsideB, area_a)
        } else if !u.top_a && !u.bottom_a && !v.top_a && !v.bottom_a {
            (AreaPiece::ContainsB, area_b)
        } else {
            (AreaPiece::Rectangle, common_frame_area(pa, pb, &u, &v))
        };
        return Bev {
            area,
            piece,
            poly: common_frame_polygon(&frame, &u, &v),
            degenerate,
            factors: [u, v],
            n_factors: 2,
            well_conditioned,
        };
    }
    let (poly, certain) = clip_general(a, b, &frame);
    let kappa = poly.vertices().iter().map(|q| q.kappa).fold(0.0, f64::max);
    let has = |f: fn(usize) -> Vertex| {
        poly.n == 4 && (0..4).all(|k| poly.vertices().iter().any(|q| q.vertex == f(k)))
    };
    let (piece, area) = if poly.n == 0 {
        (AreaPiece::Empty, 0.0)
    } else if has(Vertex::CornerA) {
        (AreaPiece::InsideB, area_a)
    } else if has(Vertex::CornerB) {
        (AreaPiece::ContainsB, area_b)
    } else {
        // Rounding can never lift the overlap above the smaller rectangle.
        let shoe = shoelace_poly(&poly).max(0.0).min(area_a).min(area_b);
        (AreaPiece::Polygon, shoe)
    };
    Bev {
        area,
        piece,
        poly,
        degenerate: false,
        factors: [
            smooth_factor(piece != AreaPiece::Empty, certain),
            smooth_factor(false, certain),
        ],
        n_factors: 1,
        well_conditioned: certain && kappa <= MAX_CROSSING_CONDITION,
    }
}

/// `len_u · len_v` of a partial overlap in the common frame (equal headings), each length
/// `min(hi) − max(lo)` from the f64 offsets and clamped to `[0, min(extents)]`.
fn common_frame_area(pa: &Prepared, pb: &Prepared, u: &Axis, v: &Axis) -> f64 {
    let (a, b) = (&pa.b, &pb.b);
    let (s, c) = if a.heading == 0.0 {
        (0.0, 1.0)
    } else {
        (pa.s, pa.c)
    };
    let (ddx, ddy) = (b.x - a.x, b.y - a.y);
    let du = ddx * c + ddy * s;
    let dv = -(ddx * s) + ddy * c;
    let len = |ax: &Axis, delta: f64, ea: f64, eb: f64| {
        let hi = if ax.top_a { ea / 2.0 } else { delta + eb / 2.0 };
        let lo = if ax.bottom_a {
            -ea / 2.0
        } else {
            delta - eb / 2.0
        };
        (hi - lo).max(0.0).min(ea).min(eb)
    };
    len(u, du, a.dx, b.dx) * len(v, dv, a.dy, b.dy)
}

/// Clips `a`'s BEV rectangle by `b`'s (closed half-planes) and returns the intersection
/// polygon with the provenance of each vertex, counter-clockwise. An empty `vertices`
/// means no overlap. For equal headings the polygon is the overlap rectangle of the
/// common frame (ties to `a`).
pub fn clip_bev(a: &Box3d, b: &Box3d) -> Clipped {
    bev_analysis(&Prepared::new(a), &Prepared::new(b)).clipped()
}

fn shoelace(points: &[[f64; 2]]) -> f64 {
    let n = points.len();
    let mut twice = 0.0;
    for k in 0..n {
        twice += cross(points[k], points[(k + 1) % n]);
    }
    twice / 2.0
}

/// [`shoelace`] of a [`Poly`]'s positions (same order, same bits).
fn shoelace_poly(poly: &Poly) -> f64 {
    let v = poly.vertices();
    let n = v.len();
    let mut twice = 0.0;
    for k in 0..n {
        twice += cross(v[k].pos, v[(k + 1) % n].pos);
    }
    twice / 2.0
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
    bev_analysis(&Prepared::new(a), &Prepared::new(b)).area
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

/// The vertical overlap, decided exactly on `z ± dz/2` ([`Axis::exact`]).
fn height_overlap(a: &Box3d, b: &Box3d) -> (f64, HeightPiece, Axis) {
    let ax = Axis::exact(a.z, a.dz, b.z, b.dz);
    if ax.arg != Ordering::Greater {
        return (0.0, HeightPiece::Empty, ax);
    }
    match (ax.top_a, ax.bottom_a) {
        (true, true) => (a.dz, HeightPiece::InsideB, ax),
        (false, false) => (b.dz, HeightPiece::ContainsB, ax),
        (top_a, bottom_a) => {
            let top = if top_a { a.z_top() } else { b.z_top() };
            let bottom = if bottom_a { a.z_bottom() } else { b.z_bottom() };
            // Rounding of the difference can never lift the overlap above either height.
            let h = (top - bottom).max(0.0).min(a.dz).min(b.dz);
            (h, HeightPiece::Partial { top_a, bottom_a }, ax)
        }
    }
}

/// The exact bounding-circle test: true only if the circumscribed circles of the two BEV
/// rectangles are disjoint, which proves `IoU = 0` (and a zero gradient).
///
/// Proof that no overlapping pair is rejected. Let `r = ½√(dx² + dy²)` be the exact
/// circumradius and `R` = [`circumradius_bound`] `>= r (1 + 1e-12 − u)` (`u = 2^-53`: the
/// squares, sum and square root of `R` err by `< 3u` relative, the factor `1 + 1e-12`
/// and its rounding lift it back). With `d` the exact centre distance, the computed
/// `d2 = fl(fl(Δx)² + fl(Δy)²) <= d² (1 + 5u)` and the computed
/// `t = fl(fl(R_a + R_b)²) >= (r_a + r_b)² (1 + 1e-12 − u)² (1 − u)³ > (r_a + r_b)² (1 + 5u)`.
/// So `d2 > t` implies `d² > (r_a + r_b)²`: the discs are disjoint, and each rectangle lies
/// in its disc. An overflow makes `R` or `t` infinite (never rejects) or makes `d2`
/// infinite only when `|Δ|` itself exceeds `f64::MAX`, far beyond any finite radius.
pub fn disjoint_by_bounding_circles(a: &Box3d, b: &Box3d, r_a: f64, r_b: f64) -> bool {
    let (ddx, ddy) = (b.x - a.x, b.y - a.y);
    let d2 = ddx * ddx + ddy * ddy;
    let t = r_a + r_b;
    d2 > t * t
}

/// The exact separating-axis test on the four edge normals of the two rectangles: true
/// only if some axis separates them (which proves `IoU = 0`), with a margin far above
/// rounding.
///
/// Proof that no overlapping pair is rejected. On `a`'s axis `e_a`, the rectangles are
/// separated when `|δ| > hx_a + hx_b |cos r| + hy_b |sin r|` (`δ = Δ · e_a`, `r = h_b − h_a`;
/// `cos r = c_a c_b + s_a s_b`, `sin r = s_b c_a − c_b s_a`). With `libm`'s sine and cosine
/// within 1 ulp (`<= 2u`, `u = 2^-53`) every computed term errs by `<= 8u S`,
/// `S = |Δx| + |Δy| + hx_a + hy_a + hx_b + hy_b`, so the computed gap exceeds the exact one
/// by at most `32u S < 4e-15 S`; the test demands a computed gap above `1e-12 S`. The
/// same on `a`'s other axis and on `b`'s two axes.
fn disjoint_by_separating_axes(pa: &Prepared, pb: &Prepared) -> bool {
    let (a, b) = (&pa.b, &pb.b);
    let (ddx, ddy) = (b.x - a.x, b.y - a.y);
    let (hxa, hya, hxb, hyb) = (a.dx / 2.0, a.dy / 2.0, b.dx / 2.0, b.dy / 2.0);
    let margin = 1e-12 * (ddx.abs() + ddy.abs() + hxa + hya + hxb + hyb);
    let cos_r = (pa.c * pb.c + pa.s * pb.s).abs();
    let sin_r = (pb.s * pa.c - pb.c * pa.s).abs();
    // Projections of Δ on e_a, e_a⊥, e_b, e_b⊥, and the half-widths of the other box.
    let tests = [
        (ddx * pa.c + ddy * pa.s, hxa + (hxb * cos_r + hyb * sin_r)),
        (
            -(ddx * pa.s) + ddy * pa.c,
            hya + (hxb * sin_r + hyb * cos_r),
        ),
        (ddx * pb.c + ddy * pb.s, hxb + (hxa * cos_r + hya * sin_r)),
        (
            -(ddx * pb.s) + ddy * pb.c,
            hyb + (hxa * sin_r + hya * cos_r),
        ),
    ];
    tests.iter().any(|&(d, w)| d.abs() - w > margin)
}

/// Either exact disjointness test ([`disjoint_by_bounding_circles`], then the separating
/// axes): a pair it accepts has `IoU = +0.0` and a zero gradient, certain.
fn provably_disjoint(pa: &Prepared, pb: &Prepared) -> bool {
    disjoint_by_bounding_circles(&pa.b, &pb.b, pa.r, pb.r) || disjoint_by_separating_axes(pa, pb)
}

/// An f64 upper bound of a box's BEV circumradius `½√(dx² + dy²)`, for
/// [`disjoint_by_bounding_circles`].
pub fn circumradius_bound(b: &Box3d) -> f64 {
    0.5 * (b.dx * b.dx + b.dy * b.dy).sqrt() * (1.0 + 1e-12)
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
    /// True exactly where the IoU has a kink at this input (`spec/iou3d.md`, "Kinks"):
    /// some overlap factor touches or has tied faces while the others overlap, or the
    /// union equals the floor. The gradient returned there is the one-sided piece of the
    /// spec.
    pub nondifferentiable: bool,
    /// True where f64 cannot pin the gradient: a decision could not be certified (the
    /// pair is within rounding of a kink it is provably not on, e.g. boxes turned by
    /// `fl(π/2)`), a crossing of nearly parallel edges has condition above
    /// [`MAX_CROSSING_CONDITION`], or the union is within rounding of the floor. The value
    /// is still accurate; the gradient is not a promise.
    pub ill_conditioned: bool,
}

/// Everything [`iou_pair`] and [`iou_pair_backward`] share.
struct Analysis {
    bev: Bev,
    h: f64,
    h_piece: HeightPiece,
    h_axis: Axis,
}

fn analyse(pa: &Prepared, pb: &Prepared) -> Analysis {
    let (a, b) = (&pa.b, &pb.b);
    let (h, h_piece, h_axis) = height_overlap(a, b);
    let bev = if provably_disjoint(pa, pb) {
        Bev {
            area: 0.0,
            piece: AreaPiece::Empty,
            poly: Poly::empty(),
            degenerate: false,
            factors: [smooth_factor(false, true), smooth_factor(false, true)],
            n_factors: 1,
            well_conditioned: true,
        }
    } else {
        bev_analysis(pa, pb)
    };
    Analysis {
        bev,
        h,
        h_piece,
        h_axis,
    }
}

/// `IoU_3d(a, b)` of one pair, with details. Boxes must be valid
/// ([`Box3d::validate`]); the public tensor ops check this.
pub fn iou_pair(params: &Iou3dParams, a: &Box3d, b: &Box3d) -> IouDetail {
    iou_prepared(params, &Prepared::new(a), &Prepared::new(b))
}

fn iou_prepared(params: &Iou3dParams, pa: &Prepared, pb: &Prepared) -> IouDetail {
    let (a, b) = (&pa.b, &pb.b);
    let an = analyse(pa, pb);
    let area = an.bev.area;
    let inter = area * an.h;
    let vol_a = a.dx * a.dy * a.dz;
    let vol_b = b.dx * b.dy * b.dz;
    let union = vol_a + vol_b - inter;
    let floored = union < params.union_floor;
    let denom = if floored { params.union_floor } else { union };
    // inter <= min(vol_a, vol_b) by construction; the final min only absorbs the last
    // rounding of the union (it acts at the level of one ulp).
    let iou = (inter / denom).min(1.0);
    let mut factors = [an.h_axis; 3];
    factors[..an.bev.n_factors].copy_from_slice(&an.bev.factors[..an.bev.n_factors]);
    let kink = has_kink(&factors[..an.bev.n_factors + 1]);
    let floor_kink = inter > 0.0 && union == params.union_floor;
    let near_floor = inter > 0.0
        && union != params.union_floor
        && (union - params.union_floor).abs() <= 8.0 * UNIT_ROUNDOFF * (vol_a + vol_b);
    let separated = factors[..an.bev.n_factors + 1]
        .iter()
        .any(|f| f.arg == Ordering::Less && f.certain);
    IouDetail {
        iou,
        bev_overlap: area,
        height_overlap: an.h,
        union,
        nondifferentiable: kink || floor_kink,
        ill_conditioned: !separated && (!an.bev.well_conditioned || near_floor),
    }
}

/// Backward of [`iou_pair`]: `d_iou · ∂IoU/∂a` and `d_iou · ∂IoU/∂b`, each in the order
/// `[x, y, z, dx, dy, dz, heading]`. At a kink this is the gradient of the one-sided
/// piece selected by the forward pass's decisions (see `spec/iou3d.md`).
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
    backward_prepared(params, &Prepared::new(a), &Prepared::new(b), d_iou)
}

fn backward_prepared(
    params: &Iou3dParams,
    pa: &Prepared,
    pb: &Prepared,
    d_iou: f64,
) -> (BoxGrad, BoxGrad) {
    let (a, b) = (&pa.b, &pb.b);
    let an = analyse(pa, pb);
    let (area, h) = (an.bev.area, an.h);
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
    match an.h_piece {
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
        let clipped = an.bev.clipped();
        let clipped = &clipped;
        match an.bev.piece {
            AreaPiece::Empty => {}
            AreaPiece::InsideB => {
                ga[3] += d_area * a.dy;
                ga[4] += d_area * a.dx;
            }
            AreaPiece::ContainsB => {
                gb[3] += d_area * b.dy;
                gb[4] += d_area * b.dx;
            }
            AreaPiece::Rectangle => polygon_backward(a, b, clipped, d_area, &mut ga, &mut gb),
            AreaPiece::Polygon => {
                let shoe = shoelace(&clipped.points);
                // The clamps of bev_analysis: pass the gradient only where the shoelace
                // value itself was used.
                if shoe > 0.0 && shoe == area {
                    polygon_backward(a, b, clipped, d_area, &mut ga, &mut gb);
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
    let frame = Frame::new(&Prepared::new(a), &Prepared::new(b));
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
    // Pairs whose bounding circles are disjoint, or that a separating axis proves disjoint,
    // have IoU exactly +0.0, the value the full computation gives them; both tests are
    // exact (they never reject an overlapping pair).
    let pa: Vec<Prepared> = boxes_a.iter().map(Prepared::new).collect();
    let pb: Vec<Prepared> = boxes_b.iter().map(Prepared::new).collect();
    let m = boxes_b.len();
    let mut out = vec![0.0; boxes_a.len() * m];
    for (i, a) in pa.iter().enumerate() {
        for (j, b) in pb.iter().enumerate() {
            if !provably_disjoint(a, b) {
                out[i * m + j] = iou_prepared(params, a, b).iou;
            }
        }
    }
    Ok(ndarray::Array2::from_shape_vec((boxes_a.len(), m), out).expect("shape matches length"))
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
    let pa: Vec<Prepared> = boxes_a.iter().map(Prepared::new).collect();
    let pb: Vec<Prepared> = boxes_b.iter().map(Prepared::new).collect();
    for (i, a) in pa.iter().enumerate() {
        for (j, b) in pb.iter().enumerate() {
            // Provably disjoint: the gradient is exactly +0.0, and adding +0.0 to an
            // accumulator that started at +0.0 never changes its bits.
            if provably_disjoint(a, b) {
                continue;
            }
            let (ga, gb) = backward_prepared(params, a, b, d_iou[[i, j]]);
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
