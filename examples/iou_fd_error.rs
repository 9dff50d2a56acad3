//! How far upstream's gradient of the IoU loss (central differences, step 1e-3, with
//! respect to the decoded prediction) is from the exact gradient, on random overlapping
//! car-sized pairs. Prints the figures quoted in `spec/iou3d.md`:
//!
//! ```text
//! cargo run --release --example iou_fd_error
//! ```
//!
//! Relative error of one pair: `|g_fd − g_exact|₂ / |g_exact|₂` over the seven
//! parameters of the prediction; also per parameter `|fd − exact| / max(|exact|, 1e-12)`,
//! and the fraction of components whose sign differs.

use liga_ref::boxes::Box3d;
use liga_ref::iou3d::{iou_pair, iou_pair_backward, Iou3dParams};
use liga_ref::iou_loss::{upstream_fd_jacobian, IouLossParams};
use liga_ref::profile::Profile;
use liga_ref::rng::SeededRng;

fn main() {
    let params = IouLossParams::for_profile(Profile::Upstream);
    let iou_p = Iou3dParams::for_profile(Profile::Upstream);
    let mut rng = SeededRng::new(2021);
    let mut rel = Vec::new();
    let mut sign_flips = 0usize;
    let mut comps = 0usize;
    let mut worst_pair = None;
    while rel.len() < 5000 {
        let g = Box3d::from_array([
            rng.uniform(5.0, 50.0),
            rng.uniform(-20.0, 20.0),
            rng.uniform(-1.5, -0.5),
            rng.uniform(3.2, 4.7),
            rng.uniform(1.4, 1.9),
            rng.uniform(1.3, 1.8),
            rng.uniform(-core::f64::consts::PI, core::f64::consts::PI),
        ]);
        let p = Box3d::from_array([
            g.x + rng.uniform(-1.0, 1.0),
            g.y + rng.uniform(-0.6, 0.6),
            g.z + rng.uniform(-0.4, 0.4),
            g.dx * rng.uniform(0.8, 1.2),
            g.dy * rng.uniform(0.8, 1.2),
            g.dz * rng.uniform(0.8, 1.2),
            g.heading + rng.uniform(-0.4, 0.4),
        ]);
        if iou_pair(&iou_p, &p, &g).iou <= 0.0 {
            continue;
        }
        let (exact, _) = iou_pair_backward(&iou_p, &p, &g, 1.0);
        let fd = upstream_fd_jacobian(&params, &p, &g, 0).expect("valid step");
        let mut num = 0.0;
        let mut den = 0.0;
        for k in 0..7 {
            num += (fd[k] - exact[k]) * (fd[k] - exact[k]);
            den += exact[k] * exact[k];
            if exact[k].abs() > 1e-9 {
                comps += 1;
                if fd[k].signum() != exact[k].signum() {
                    sign_flips += 1;
                }
            }
        }
        let r = (num / den).sqrt();
        if worst_pair.as_ref().is_none_or(|(w, _, _)| r > *w) {
            worst_pair = Some((r, p, g));
        }
        rel.push(r);
    }
    rel.sort_by(|a, b| a.partial_cmp(b).expect("finite"));
    let q = |f: f64| rel[((rel.len() - 1) as f64 * f) as usize];
    println!("pairs: {}", rel.len());
    println!("median relative error: {:.3e}", q(0.5));
    println!("90th percentile:       {:.3e}", q(0.9));
    println!("99th percentile:       {:.3e}", q(0.99));
    println!("worst:                 {:.3e}", rel[rel.len() - 1]);
    println!("components with a sign flip: {sign_flips} of {comps}");
    if let Some((r, p, g)) = worst_pair {
        println!(
            "worst pair (rel {r:.3e}):\n  pred {:?}\n  gt   {:?}",
            p.to_array(),
            g.to_array()
        );
    }
}
