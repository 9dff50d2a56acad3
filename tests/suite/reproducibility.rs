//! The reproducibility rule for every op's golden fixtures (`spec/fixtures.md`,
//! "Reproducibility"): every golden output and gradient must be reproducible within its
//! group's tolerance by an exact implementation that evaluates the formula in another
//! order. Checked on EVERY case of EVERY registered op by re-running the case on inputs
//! perturbed by a few ulps, a stand-in for the rounding of another evaluation order.
//!
//! The perturbation keeps the structure a decision rests on: it is a function of the
//! value (equal inputs stay equal, so equal headings, coincident centres and tied sizes
//! stay tied), it leaves zeros, integers and short dyadic values (multiples of 2^-10,
//! magnitude below 2^40) alone (hand-built exact configurations stay exact, labels and
//! ids stay integers), and it never touches the inputs an op lists in
//! `Reproducibility::exact_inputs`. Cases flagged with one of the op's
//! `Reproducibility::exempt_flags` are skipped (they sit exactly at a decision that the
//! op's own tests check); cases flagged `forward_only` have no gradients to check. The
//! elements a case lists in `f64_unstable` (decisions decided exactly whose margin is
//! below the f64 error of a straightforward evaluation) are exempt one by one, as in
//! f64 `verify`, and counted.

use std::path::Path;

use liga_ref::fixtures::{tensors_from_json, FixtureFile};
use liga_ref::gradcheck::Tolerance;
use liga_ref::registry::{self, Op, Role};
use liga_ref::tensor::TensorMap;
use liga_ref::verify::read_suite;
use ndarray::Dimension;

/// The flag of a case without cotangents or gradients (`spec/fixtures.md`).
const FORWARD_ONLY: &str = "forward_only";

/// SplitMix64: a fixed hash of a value's bits.
fn mix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

fn kept_exactly(v: f64) -> bool {
    !v.is_finite() || v == 0.0 || ((v * 1024.0).fract() == 0.0 && v.abs() < (1u64 << 40) as f64)
}

/// `v (1 + k 2^-52)` with `k` in ±{1, 2, 3, 4} a function of `v`'s bits and `seed`.
fn perturb(v: f64, seed: u64) -> f64 {
    if kept_exactly(v) {
        return v;
    }
    let h = mix(v.to_bits() ^ mix(seed));
    let k = (1 + (h & 3)) as f64 * if h & 4 == 0 { 1.0 } else { -1.0 };
    v * (1.0 + k * f64::EPSILON)
}

fn allowed(tol: Tolerance, expected: f64) -> f64 {
    tol.atol + tol.rtol * expected.abs()
}

struct Outcome {
    checked: usize,
    exempt: usize,
    /// Elements exempt as `f64_unstable` (per perturbation).
    unstable_elements: usize,
    forward_only: usize,
    failures: Vec<String>,
}

fn check_file(op: &dyn Op, file: &FixtureFile, out: &mut Outcome) {
    let hook = op.reproducibility();
    let has_gradients = op.tensors().iter().any(|t| t.role == Role::Gradient);
    let role_of = |name: &str| op.tensors().iter().find(|t| t.name == name).map(|t| t.role);
    for (group, case) in file.cases() {
        let what = format!("{} case {} ({})", file.op, case.id, case.name);
        let forward_only = case.flags.iter().any(|f| f == FORWARD_ONLY);
        if forward_only {
            out.forward_only += 1;
            if !case.gradients.is_empty() || !case.cotangents.is_empty() {
                out.failures.push(format!(
                    "{what}: flagged {FORWARD_ONLY} but has cotangents or gradients"
                ));
            }
        } else if has_gradients && case.gradients.is_empty() {
            out.failures.push(format!(
                "{what}: the op is differentiable but the case has no gradients and is not flagged {FORWARD_ONLY}"
            ));
        }
        if case
            .flags
            .iter()
            .any(|f| hook.exempt_flags.contains(&f.as_str()))
        {
            out.exempt += 1;
            continue;
        }
        let mut inputs: TensorMap = tensors_from_json(&case.inputs, "inputs").unwrap();
        inputs.extend(tensors_from_json(&case.cotangents, "cotangents").unwrap());
        let expected = tensors_from_json(&case.outputs, "outputs").unwrap();
        let expected_gradients = tensors_from_json(&case.gradients, "gradients").unwrap();
        for seed in [1u64, 2] {
            let perturbed: TensorMap = inputs
                .iter()
                .map(|(name, t)| {
                    let exact =
                        hook.exact_inputs.contains(&name.as_str()) || role_of(name).is_none();
                    let t = if exact {
                        t.clone()
                    } else {
                        t.mapv(|v| perturb(v, seed))
                    };
                    (name.clone(), t)
                })
                .collect();
            let got = match op.run(&group.params, &perturbed, &what) {
                Ok(g) => g,
                Err(e) => {
                    out.failures.push(format!(
                        "{what}, perturbation {seed}: the op rejected the perturbed inputs: {e}"
                    ));
                    continue;
                }
            };
            for (part, map, tol) in [
                ("output", &expected, group.tolerance),
                ("gradient", &expected_gradients, group.gradient_tolerance),
            ] {
                for (name, e) in map.iter() {
                    let Some(g) = got.get(name) else {
                        out.failures.push(format!("{what}: {part} {name} missing"));
                        continue;
                    };
                    let unstable = case.f64_unstable.get(name);
                    let is_unstable = |index: &ndarray::IxDyn| {
                        unstable.is_some_and(|list| list.iter().any(|u| u[..] == *index.slice()))
                    };
                    out.unstable_elements += unstable.map_or(0, Vec::len);
                    let worst = e
                        .indexed_iter()
                        .zip(g.iter())
                        .filter(|((index, _), _)| !is_unstable(index))
                        .filter(|((_, &ev), &gv)| {
                            if ev.is_finite() {
                                let within = (gv - ev).abs() <= allowed(tol, ev);
                                !within
                            } else {
                                !(gv.to_bits() == ev.to_bits() || (gv.is_nan() && ev.is_nan()))
                            }
                        })
                        .max_by(|a, b| {
                            let r = |((_, &ev), &gv): &((ndarray::IxDyn, &f64), &f64)| {
                                (gv - ev).abs() / allowed(tol, ev)
                            };
                            r(a).total_cmp(&r(b))
                        });
                    if let Some(((index, &ev), &gv)) = worst {
                        out.failures.push(format!(
                            "{what}, perturbation {seed}: {part} {name}{:?} = {gv:e}, golden {ev:e}, allowed ±{:e}",
                            index.slice(),
                            allowed(tol, ev)
                        ));
                    }
                }
            }
        }
        out.checked += 1;
    }
}

/// The rule, on every case of every registered op.
#[test]
fn every_golden_case_survives_a_perturbation_of_a_few_ulps() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures");
    let files = read_suite(&dir).unwrap();
    let mut out = Outcome {
        checked: 0,
        exempt: 0,
        unstable_elements: 0,
        forward_only: 0,
        failures: Vec::new(),
    };
    for op in registry::all() {
        let file = files
            .iter()
            .find(|f| f.op == op.id())
            .unwrap_or_else(|| panic!("no fixture file for {}", op.id()));
        check_file(op, file, &mut out);
    }
    assert!(
        out.failures.is_empty(),
        "{} of the golden cases are not reproducible within their tolerance under a perturbation of a few ulps.\n\
         Fix each by (a) flagging the case `forward_only` (no cotangents, no gradients) if its gradient is ill-conditioned, \
         (b) a tolerance set from the case's conditioning, or (c) if the case sits exactly at a decision, a flag listed in the \
         op's `Reproducibility::exempt_flags` (spec/fixtures.md, \"Reproducibility\"):\n{}",
        out.failures.len(),
        out.failures.join("\n")
    );
    assert!(out.checked > 50, "only {} cases checked", out.checked);
    eprintln!(
        "reproducibility: {} cases perturbed, {} exempt, {} forward-only, {} f64_unstable element(s) exempt over the perturbations",
        out.checked, out.exempt, out.forward_only, out.unstable_elements
    );
}

/// The perturbation itself: a function of the value, a few ulps, exact values kept.
#[test]
fn the_perturbation_keeps_ties_and_moves_a_few_ulps() {
    let v = 0.2f64;
    assert_eq!(perturb(v, 1), perturb(v, 1));
    assert_ne!(perturb(v, 1), v);
    assert!((perturb(v, 1) - v).abs() <= 4.0 * f64::EPSILON * v * (1.0 + f64::EPSILON));
    for exact in [0.0, 2.0, -3.5, 0.25, 1e6, f64::NAN] {
        assert!(perturb(exact, 1).to_bits() == exact.to_bits(), "{exact}");
    }
    let moved = (0..64).filter(|&s| perturb(1.56, s) != 1.56).count();
    assert_eq!(moved, 64);
}
