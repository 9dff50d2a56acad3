//! The logistic functions the detection losses share: the stable softplus and sigmoid,
//! and the sigmoid focal loss of one logit with its derivative. The 3D head's `L_cls`
//! ([`crate::det_loss`]) and the 2D head's focal term ([`crate::head2d::loss`]) both
//! call [`focal`], so the two heads compute the same bits for the same logit.

/// `softplus(x) = log(1 + eˣ) = max(x, 0) + log1p(exp(−|x|))`.
pub fn softplus(x: f64) -> f64 {
    x.max(0.0) + libm::log1p(libm::exp(-x.abs()))
}

/// `σ(x)`, stable on both sides.
pub fn sigmoid(x: f64) -> f64 {
    if x >= 0.0 {
        1.0 / (1.0 + libm::exp(-x))
    } else {
        let e = libm::exp(x);
        e / (1.0 + e)
    }
}

/// `q^γ`, with the paper's `γ = 2` as an exact product (the other values through libm).
fn pow_gamma(q: f64, gamma: f64) -> f64 {
    if gamma == 2.0 {
        q * q
    } else {
        libm::pow(q, gamma)
    }
}

/// The sigmoid focal term of one logit and its derivative: `(FL(x, z), ∂FL/∂x)`, with
/// `z` the one-hot target (`positive`), weight `α` on positives and `1 − α` on negatives.
///
/// One `exp` and one `log1p`: `e = exp(−|x|)`; for `x >= 0`, `p = 1/(1 + e)`,
/// `1 − p = e/(1 + e)` (swapped for `x < 0`); `−log p = max(−x, 0) + log1p(e)`,
/// `−log(1 − p) = max(x, 0) + log1p(e)` (the stable `softplus`). Then
/// `FL = α (1 − p)^γ (−log p)` for a positive and `(1 − α) p^γ (−log(1 − p))` for a
/// negative.
pub fn focal(x: f64, positive: bool, alpha: f64, gamma: f64) -> (f64, f64) {
    let e = libm::exp(-x.abs());
    let (big, small) = (1.0 / (1.0 + e), e / (1.0 + e));
    let (p, q) = if x >= 0.0 { (big, small) } else { (small, big) };
    let l = libm::log1p(e);
    if positive {
        let s = (-x).max(0.0) + l; // −log p
        let qg = pow_gamma(q, gamma);
        (alpha * qg * s, -(alpha * qg) * (gamma * p * s + q))
    } else {
        let s = x.max(0.0) + l; // −log(1 − p)
        let pg = pow_gamma(p, gamma);
        (
            (1.0 - alpha) * pg * s,
            (1.0 - alpha) * pg * (gamma * q * s + p),
        )
    }
}
