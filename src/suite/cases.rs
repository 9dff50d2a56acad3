//! The golden-fixture generator: named case functions, one file per op.
//!
//! The generator is the only source of fixtures. Each op has a `cases.rs` beside its
//! math module (e.g. [`crate::plane_sweep::cases`]) whose public functions each build
//! one case ([`CaseSpec`]: parameters, inputs, cotangents, flags,
//! a comment); [`build_fixture`] runs every case through the op's [`Op::run`] — the
//! same path as `liga-ref run` — and assembles the fixture file. `liga-ref generate`
//! writes [`suite`]; a test regenerates it and fails on any byte of drift.
//!
//! Seeds: every case draws its random inputs from [`SeededRng`] seeded with
//! [`case_seed`]`(name)`, so adding or reordering cases never changes another case.

use std::collections::BTreeMap;

use crate::fixtures::{
    tensors_to_json, Case, FixtureFile, FlagNote, Generator, TestGroup, FIXTURE_SCHEMA_VERSION,
    SCHEMA,
};
use crate::gradcheck::Tolerance;
use crate::profile::Profile;
use crate::registry::{self, Op, Role};
use crate::rng::SeededRng;
use crate::tensor::TensorMap;
use crate::{Error, Result};

/// The suite seed (the first day of ICCV 2021, 2021-10-11, as a number).
pub const SUITE_SEED: u64 = 20211011;

/// FNV-1a, 64-bit: a fixed, documented string hash.
pub fn fnv1a64(text: &str) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in text.bytes() {
        h ^= b as u64;
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

/// The seed of the case function called `name`: `SUITE_SEED XOR fnv1a64(name)`.
pub fn case_seed(name: &str) -> u64 {
    SUITE_SEED ^ fnv1a64(name)
}

/// A generator seeded for the case function called `name`.
pub fn case_rng(name: &str) -> SeededRng {
    SeededRng::new(case_seed(name))
}

/// One case before it is run.
#[derive(Clone, Debug)]
pub struct CaseSpec {
    /// The case function's name.
    pub name: &'static str,
    /// One line on what it is.
    pub comment: String,
    /// Edge cases it probes (each defined in the op's notes).
    pub flags: Vec<&'static str>,
    /// Its group; cases of one group must share profile and parameters.
    pub group: &'static str,
    /// The profile its parameters follow.
    pub profile: Profile,
    /// The op's full parameters.
    pub params: serde_json::Value,
    /// Inputs and cotangents, by name.
    pub inputs: TensorMap,
}

/// Runs `cases` through `op` and assembles its fixture file.
///
/// Errors if a case uses an undefined flag, if two cases of one group disagree on
/// parameters, or if the op rejects a case's inputs.
pub fn build_fixture(
    op: &dyn Op,
    notes: &[(&str, &str)],
    tolerance: Tolerance,
    gradient_tolerance: Tolerance,
    cases: Vec<CaseSpec>,
) -> Result<FixtureFile> {
    let notes: BTreeMap<String, FlagNote> = notes
        .iter()
        .map(|(flag, text)| {
            (
                flag.to_string(),
                FlagNote {
                    description: text.to_string(),
                },
            )
        })
        .collect();
    let docs = op.tensors();
    let role_of = |name: &str| docs.iter().find(|d| d.name == name).map(|d| d.role);
    let mut groups: Vec<TestGroup> = Vec::new();
    let mut id = 0u32;
    for spec in cases {
        id += 1;
        for flag in &spec.flags {
            if !notes.contains_key(*flag) {
                return Err(Error::param(
                    format!("cases::{}::{}", op.id(), spec.name),
                    format!("flag `{flag}` is not defined in the op's notes"),
                ));
            }
        }
        let results = crate::registry::run_checked_owned(
            op,
            &spec.params,
            &spec.inputs,
            &format!("case `{}`", spec.name),
        )?;
        let mut inputs = TensorMap::new();
        let mut cotangents = TensorMap::new();
        for (name, t) in &spec.inputs {
            match role_of(name) {
                Some(Role::Cotangent) => cotangents.insert(name.clone(), t.clone()),
                _ => inputs.insert(name.clone(), t.clone()),
            };
        }
        // The op's float32 judgement of this case (None: the op has no model yet).
        let f32_judgement = op.f32_model(&spec.params, &spec.inputs, &results)?;
        if let Some(j) = &f32_judgement {
            j.check_covers(op.id(), &results)?;
        }
        let (f32_tolerance, f32_unstable) = match &f32_judgement {
            Some(j) => {
                let (tol, unstable) = j.to_json(&results);
                (Some(tol), unstable)
            }
            None => (None, BTreeMap::new()),
        };
        // The decisions a correct f64 implementation can take the other way.
        let f64_unstable = match op.f64_model(&spec.params, &spec.inputs, &results)? {
            Some(j) => crate::float32::unstable_fields(&j, &results),
            None => BTreeMap::new(),
        };
        let mut outputs = TensorMap::new();
        let mut gradients = TensorMap::new();
        for (name, t) in results {
            match role_of(&name) {
                Some(Role::Gradient) => gradients.insert(name, t),
                _ => outputs.insert(name, t),
            };
        }
        let case = Case {
            id,
            name: spec.name.to_string(),
            comment: spec.comment,
            flags: spec.flags.iter().map(|f| f.to_string()).collect(),
            seed: case_seed(spec.name),
            inputs: tensors_to_json(&inputs),
            outputs: tensors_to_json(&outputs),
            cotangents: tensors_to_json(&cotangents),
            gradients: tensors_to_json(&gradients),
            f32_tolerance,
            f32_unstable,
            f64_unstable,
        };
        match groups.iter_mut().find(|g| g.name == spec.group) {
            Some(g) => {
                if g.params != spec.params || g.profile != spec.profile {
                    return Err(Error::param(
                        format!("cases::{}::{}", op.id(), spec.name),
                        format!("group `{}` already has other parameters", spec.group),
                    ));
                }
                g.cases.push(case);
            }
            None => groups.push(TestGroup {
                name: spec.group.to_string(),
                profile: spec.profile,
                params: spec.params,
                tolerance,
                gradient_tolerance,
                cases: vec![case],
            }),
        }
    }
    // Groups keep first-appearance order, but ids must run in file order: renumber.
    let mut next = 0u32;
    for g in &mut groups {
        for c in &mut g.cases {
            next += 1;
            c.id = next;
        }
    }
    Ok(FixtureFile {
        schema: SCHEMA.to_string(),
        schema_version: FIXTURE_SCHEMA_VERSION,
        generator: Generator::this(),
        op: op.id().to_string(),
        equation: op.equation().to_string(),
        spec: op.spec_page().to_string(),
        seed: SUITE_SEED,
        number_of_cases: id as usize,
        notes,
        test_groups: groups,
    })
}

/// Every op's fixture file, in paper order.
pub fn suite() -> Result<Vec<FixtureFile>> {
    registry::REGISTRY.iter().map(|e| (e.fixture)()).collect()
}
