//! The decisions of the rotated IoU, made exactly on the f64 box parameters
//! (`spec/iou3d.md`, "Decisions: exact predicates").
//!
//! **The model.** A box's BEV rectangle is the exact real rectangle of its f64 parameters:
//! centre `(x, y)`, half-extents `dx/2`, `dy/2`, axes `e = (cos h, sin h)` and
//! `e⊥ = (−sin h, cos h)` with the *true* cosine and sine of the f64 heading `h`. Every
//! decision (which face bounds the overlap, whether two faces or edges coincide, whether
//! rectangles touch) is the sign of a real number built from those parameters, and is taken
//! from that real number, not from rounded corners.
//!
//! **Why equal headings are the only exact BEV degeneracy.** All f64 values are rationals.
//! If `h_a ≠ h_b`, write `h_a = p t`, `h_b = q t` with integers `p ≠ q` and a rational
//! `t ≠ 0`; `z = e^{it}` is transcendental (Lindemann–Weierstrass). "Corner `(u, v)` of `b`
//! lies on the line `u' = ±dx_a/2` of `a`" reads, in `a`'s frame,
//! `Δx cos h_a + Δy sin h_a + u cos(h_b − h_a) − v sin(h_b − h_a) ∓ dx_a/2 = 0`, a Laurent
//! polynomial in `z` with rational coefficients whose monomials are `z^{±p}`, `z^{±(q−p)}`
//! and the constant `∓dx_a/2 ≠ 0`; the constant cannot cancel (the other monomials are not
//! constant because `q ≠ p`, and `p = 0` only removes the `Δ` terms), so the polynomial is
//! not zero and `z` is not its root. The same holds for the `v'` lines and for corners of
//! `a` against lines of `b`. Hence with different headings no corner lies on a line of the
//! other box, no edges are parallel, and the rectangles never touch: the BEV overlap is
//! smooth there. With `h_a = h_b = h` both rectangles share their axes and the overlap is
//! the product of two interval overlaps in the common frame, whose end points are compared
//! below. For `h ≠ 0`, `δ = Δx cos h + Δy sin h` (and the `v` analogue) equals a rational
//! `r` only if `Δ = 0` and `r = 0` (the same argument with the monomials `z^{±1}`), so an
//! end-point tie needs coincident centres; for `h = 0` the offsets are the rationals
//! `x_b − x_a`, `y_b − y_a` and the comparisons are exact sums of f64 values.
//!
//! **Certified signs.** Where the real number is provably nonzero but not a short sum of
//! f64 values (equal headings `h ≠ 0` with distinct centres; every test of the general
//! clipper), its sign is read from an f64 evaluation only when the value exceeds a forward
//! error bound; otherwise the decision is *uncertain*, the pair is ill-conditioned, and its
//! gradient is not a promise (`spec/fixtures.md`, "Reproducibility").

use core::cmp::Ordering;

/// The unit roundoff of f64, `2^-53`.
pub const UNIT_ROUNDOFF: f64 = f64::EPSILON / 2.0;

/// Knuth's two-sum: `a + b = s + err` exactly (no overflow assumed).
fn two_sum(a: f64, b: f64) -> (f64, f64) {
    let s = a + b;
    let bb = s - a;
    let err = (a - (s - bb)) + (b - bb);
    (s, err)
}

/// The exact sign of `Σ terms` (at most 8 terms), by Shewchuk's grow-expansion with zero
/// elimination: the sum is kept as a non-overlapping expansion, whose largest component has
/// the sign of the sum. `None` if an intermediate overflowed (terms near `f64::MAX`).
pub fn exact_sum_sign(terms: &[f64]) -> Option<Ordering> {
    assert!(terms.len() <= 8, "exact_sum_sign takes at most 8 terms");
    let mut e = [0.0f64; 8];
    let mut n = 0;
    for &t in terms {
        let mut q = t;
        let mut m = 0;
        for i in 0..n {
            let (s, err) = two_sum(q, e[i]);
            if err != 0.0 {
                e[m] = err;
                m += 1;
            }
            q = s;
        }
        if q != 0.0 {
            e[m] = q;
            m += 1;
        }
        n = m;
    }
    if e[..n].iter().any(|v| !v.is_finite()) {
        return None;
    }
    Some(match n {
        0 => Ordering::Equal,
        _ if e[n - 1] > 0.0 => Ordering::Greater,
        _ => Ordering::Less,
    })
}

/// A sign and whether it is certain.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Sign {
    pub ord: Ordering,
    pub certain: bool,
}

impl Sign {
    pub fn exact(ord: Option<Ordering>) -> Self {
        match ord {
            Some(ord) => Sign { ord, certain: true },
            None => Sign {
                ord: Ordering::Equal,
                certain: false,
            },
        }
    }

    /// The sign of an f64 value `v` known to be within `bound` of a real number that is
    /// not zero: certain when `|v| > bound`.
    pub fn bounded(v: f64, bound: f64) -> Self {
        Sign {
            ord: v.partial_cmp(&0.0).unwrap_or(Ordering::Equal),
            certain: v.abs() > bound,
        }
    }
}

/// The overlap of two intervals on one axis: `a = [−ha, ha]` and `b = [δ − hb, δ + hb]`
/// in `a`'s frame, decided from the signs of `δ + σ_a ha + σ_b hb` (σ = ±1).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Axis {
    /// `a`'s upper end bounds the overlap: `hi_a <= hi_b` (a tie goes to `a`).
    pub top_a: bool,
    /// `a`'s lower end bounds the overlap: `lo_a >= lo_b` (a tie goes to `a`).
    pub bottom_a: bool,
    /// The sign of the overlap length `min(hi) − max(lo)`: `Less` separated, `Equal`
    /// touching, `Greater` overlapping.
    pub arg: Ordering,
    /// `hi_a = hi_b` or `lo_a = lo_b` exactly.
    pub tie: bool,
    /// Every sign used was certain.
    pub certain: bool,
}

impl Axis {
    /// Decides the axis from `sign(σ_a, σ_b)` = the sign of `δ + σ_a ha + σ_b hb`.
    pub fn decide(sign: impl Fn(f64, f64) -> Sign) -> Self {
        let hi = sign(-1.0, 1.0); // hi_b − hi_a
        let lo = sign(1.0, -1.0); // lo_b − lo_a
        let top_a = hi.ord != Ordering::Less;
        let bottom_a = lo.ord != Ordering::Greater;
        let arg = match (top_a, bottom_a) {
            // One interval inside the other: the length is 2ha or 2hb > 0.
            (true, true) | (false, false) => Sign::exact(Some(Ordering::Greater)),
            // hi_a − lo_b = −(δ − ha − hb).
            (true, false) => {
                let s = sign(-1.0, -1.0);
                Sign {
                    ord: s.ord.reverse(),
                    certain: s.certain,
                }
            }
            // hi_b − lo_a = δ + ha + hb.
            (false, true) => sign(1.0, 1.0),
        };
        Axis {
            top_a,
            bottom_a,
            arg: arg.ord,
            tie: hi.ord == Ordering::Equal || lo.ord == Ordering::Equal,
            certain: hi.certain && lo.certain && arg.certain,
        }
    }

    /// The axis of two f64 intervals given by centre and full extent, `c_a ± e_a/2` and
    /// `c_b ± e_b/2`, decided exactly (the height axis; the BEV axes at heading 0).
    pub fn exact(c_a: f64, e_a: f64, c_b: f64, e_b: f64) -> Self {
        Axis::decide(|sa, sb| {
            Sign::exact(exact_sum_sign(&[c_b, -c_a, sa * 0.5 * e_a, sb * 0.5 * e_b]))
        })
    }
}

/// The kink rule (`spec/iou3d.md`): the intersection volume is a product of factors
/// `f_k = max(0, arg_k)` (the two BEV axes and the height when the headings are equal; the
/// smooth BEV area and the height otherwise). It is differentiable when some factor is
/// strictly separated (0 in a neighbourhood) or when two factors touch (the product is
/// second order); it has a kink when exactly one factor touches, or when all overlap and
/// some end points tie.
pub fn has_kink(axes: &[Axis]) -> bool {
    if axes.iter().any(|a| a.arg == Ordering::Less) {
        return false;
    }
    match axes.iter().filter(|a| a.arg == Ordering::Equal).count() {
        0 => axes.iter().any(|a| a.tie),
        1 => true,
        _ => false,
    }
}
