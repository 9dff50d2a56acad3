//! The golden fixture suite: no drift from the generator, exact round trip, a manifest
//! that matches, and `verify` that passes the oracle's own results and fails perturbed
//! ones with the right case named.

use std::fs;
use std::path::{Path, PathBuf};

use liga_ref::fixtures::{
    read_fixture_file, render_suite, tensors_from_json, tensors_to_json, write_suite, FixtureFile,
    MANIFEST_FILE,
};
use liga_ref::registry;
use liga_ref::verify::{read_suite, verify, CandidateFile, CandidateResult, VerifyOptions};
use liga_ref::{cases, Error};

fn committed() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures")
}

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("liga-ref-test-{}-{name}", std::process::id()));
    let _ = fs::remove_dir_all(&dir);
    fs::create_dir_all(&dir).unwrap();
    dir
}

/// The committed fixtures are exactly what the generator writes today.
#[test]
fn committed_fixtures_match_the_generator_byte_for_byte() {
    let suite = cases::suite().unwrap();
    liga_ref::fixtures::check_suite(&committed(), &render_suite(&suite)).unwrap();
}

#[test]
fn regeneration_is_deterministic() {
    let a = render_suite(&cases::suite().unwrap());
    let b = render_suite(&cases::suite().unwrap());
    assert_eq!(a, b);
}

#[test]
fn every_op_has_a_fixture_file_listed_in_the_manifest() {
    let files = read_suite(&committed()).unwrap();
    let ops: Vec<&str> = registry::all().iter().map(|o| o.id()).collect();
    let listed: Vec<&str> = files.iter().map(|f| f.op.as_str()).collect();
    assert_eq!(ops, listed);
}

/// Reading a fixture back gives the same bits, and re-running every case through the
/// op reproduces every output and gradient bit for bit.
#[test]
fn fixtures_round_trip_and_reproduce_exactly() {
    for file in read_suite(&committed()).unwrap() {
        let op = registry::by_name(&file.op).unwrap();
        for (group, case) in file.cases() {
            let mut inputs = tensors_from_json(&case.inputs, "inputs").unwrap();
            inputs.extend(tensors_from_json(&case.cotangents, "cotangents").unwrap());
            let results = op.run(&group.params, &inputs, "fixture").unwrap();
            let mut expected = case.outputs.clone();
            expected.extend(case.gradients.clone());
            let got = tensors_to_json(&results);
            assert_eq!(got.len(), expected.len(), "{} case {}", file.op, case.id);
            for (name, t) in &expected {
                let g = &got[name];
                assert_eq!(g.shape, t.shape, "{} case {} {name}", file.op, case.id);
                for (a, b) in g.data.iter().zip(&t.data) {
                    assert_eq!(
                        a.0.to_bits(),
                        b.0.to_bits(),
                        "{} case {} {name}",
                        file.op,
                        case.id
                    );
                }
            }
        }
    }
}

#[test]
fn every_case_has_flags_a_comment_and_gradients_where_the_op_is_differentiable() {
    for file in read_suite(&committed()).unwrap() {
        for (_, case) in file.cases() {
            assert!(
                !case.flags.is_empty(),
                "{} case {} has no flags",
                file.op,
                case.id
            );
            assert!(!case.comment.is_empty());
            if !case.cotangents.is_empty() {
                assert!(
                    !case.gradients.is_empty(),
                    "{} case {} has cotangents but no gradients",
                    file.op,
                    case.id
                );
            }
        }
    }
}

fn candidate_from_oracle(file: &FixtureFile) -> CandidateFile {
    CandidateFile {
        schema: "liga-ref-candidate".into(),
        schema_version: 1,
        op: file.op.clone(),
        implementation: "the oracle's own fixture values".into(),
        results: file
            .cases()
            .map(|(_, c)| CandidateResult {
                id: c.id,
                outputs: c.outputs.clone(),
                gradients: c.gradients.clone(),
            })
            .collect(),
    }
}

fn write_candidate(dir: &Path, cand: &CandidateFile) {
    fs::write(
        dir.join(format!("{}.json", cand.op)),
        serde_json::to_string(cand).unwrap(),
    )
    .unwrap();
}

#[test]
fn verify_passes_the_oracle_and_fails_a_perturbed_candidate_naming_the_case() {
    let dir = scratch("verify");
    let files = read_suite(&committed()).unwrap();
    for f in &files {
        write_candidate(&dir, &candidate_from_oracle(f));
    }
    let reports = verify(&committed(), &dir, &VerifyOptions::default()).unwrap();
    assert!(
        reports.iter().all(|r| r.all_passed()),
        "{}",
        liga_ref::verify::render_reports(&reports)
    );

    // Perturb one element of one output of case 3 of the first op by 1e-9.
    let mut cand = candidate_from_oracle(&files[0]);
    let target = cand.results.iter_mut().find(|r| r.id == 3).unwrap();
    let tensor = target.outputs.values_mut().next().unwrap();
    tensor.data[0].0 += 1e-9;
    write_candidate(&dir, &cand);
    let reports = verify(&committed(), &dir, &VerifyOptions::default()).unwrap();
    let r = &reports[0];
    assert!(!r.all_passed());
    assert_eq!(r.failures.len(), 1);
    assert_eq!(r.failures[0].id, 3);
    let text = liga_ref::verify::render_reports(&reports);
    assert!(
        text.contains(&format!("FAIL {} case 3", files[0].op)),
        "{text}"
    );

    // A missing case fails too, and so does a wrong shape.
    let mut cand = candidate_from_oracle(&files[0]);
    cand.results.retain(|r| r.id != 2);
    let t = cand.results[0].outputs.values_mut().next().unwrap();
    t.shape.insert(0, 1);
    write_candidate(&dir, &cand);
    let reports = verify(&committed(), &dir, &VerifyOptions::default()).unwrap();
    let failed: Vec<u32> = reports[0].failures.iter().map(|f| f.id).collect();
    assert_eq!(failed, vec![1, 2]);
    let _ = fs::remove_dir_all(&dir);
}

#[test]
fn verify_rejects_unknown_schema_versions_and_corrupted_fixtures() {
    // A candidate with schema_version 2.
    let dir = scratch("schema");
    let files = read_suite(&committed()).unwrap();
    let mut cand = serde_json::to_value(candidate_from_oracle(&files[0])).unwrap();
    cand["schema_version"] = 2.into();
    fs::write(dir.join(format!("{}.json", files[0].op)), cand.to_string()).unwrap();
    let options = VerifyOptions {
        ops: vec![files[0].op.clone()],
        ..VerifyOptions::default()
    };
    assert!(matches!(
        verify(&committed(), &dir, &options),
        Err(Error::Schema { .. })
    ));

    // A copy of the fixtures with one byte changed fails the manifest digest.
    let fx = scratch("corrupt");
    write_suite(&fx, &render_suite(&cases::suite().unwrap())).unwrap();
    let victim = fx.join(files[0].file_name());
    let mut text = fs::read_to_string(&victim).unwrap();
    text = text.replacen("\"comment\": \"", "\"comment\": \"X", 1);
    fs::write(&victim, text).unwrap();
    match read_suite(&fx) {
        Err(Error::Format { path, reason }) => {
            assert_eq!(path, victim);
            assert!(reason.contains("SHA-256"), "{reason}");
        }
        other => panic!("expected a digest error, got {other:?}"),
    }

    // A missing manifest is an I/O error naming it.
    fs::remove_file(fx.join(MANIFEST_FILE)).unwrap();
    assert!(
        matches!(read_suite(&fx), Err(Error::Io { path, .. }) if path.ends_with(MANIFEST_FILE))
    );

    // Truncated JSON is a format error with serde's position.
    let half = fs::read_to_string(&victim).unwrap();
    fs::write(&victim, &half[..half.len() / 2]).unwrap();
    assert!(matches!(
        read_fixture_file(&victim),
        Err(Error::Format { .. })
    ));
    let _ = fs::remove_dir_all(&dir);
    let _ = fs::remove_dir_all(&fx);
}

#[test]
fn check_reports_drift_missing_and_extra_files() {
    let fx = scratch("drift");
    let rendered = render_suite(&cases::suite().unwrap());
    write_suite(&fx, &rendered).unwrap();
    liga_ref::fixtures::check_suite(&fx, &rendered).unwrap();
    fs::write(fx.join("stray.json"), "{}").unwrap();
    let first = fx.join(&rendered[0].name);
    fs::write(&first, "changed").unwrap();
    match liga_ref::fixtures::check_suite(&fx, &rendered) {
        Err(Error::Drift(msg)) => {
            assert!(msg.contains("stray.json"), "{msg}");
            assert!(msg.contains(&rendered[0].name), "{msg}");
        }
        other => panic!("expected drift, got {other:?}"),
    }
    let _ = fs::remove_dir_all(&fx);
}

/// A readable index of the suite for human review: ids, names, flags and shapes, no
/// numbers (the numbers live in the fixtures alone).
#[test]
fn suite_index_snapshot() {
    let mut index = String::new();
    for file in cases::suite().unwrap() {
        index.push_str(&format!(
            "{} ({}, {}): {} cases\n",
            file.op, file.equation, file.spec, file.number_of_cases
        ));
        for group in &file.test_groups {
            index.push_str(&format!("  group {} [{}]\n", group.name, group.profile));
            for case in &group.cases {
                let shapes: Vec<String> = case
                    .inputs
                    .iter()
                    .chain(case.outputs.iter())
                    .map(|(k, t)| format!("{k}{:?}", t.shape))
                    .collect();
                index.push_str(&format!(
                    "    {:>3} {} [{}]\n        {}\n",
                    case.id,
                    case.name,
                    case.flags.join(", "),
                    shapes.join(" ")
                ));
            }
        }
    }
    insta::assert_snapshot!(index);
}

/// Every registered op has its spec page, and the index `spec/README.md` names its
/// module and its fixture file.
#[test]
fn every_op_has_a_spec_page_and_an_index_row() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let index = fs::read_to_string(root.join("spec/README.md")).unwrap();
    for op in registry::all() {
        let page = op.spec_page().split('#').next().unwrap();
        assert!(
            root.join(page).is_file(),
            "{}: spec page {page} is missing",
            op.name()
        );
        // `liga_ref::imitation::update_running_scale` lives in module `imitation`.
        let module = op
            .module()
            .trim_start_matches("liga_ref::")
            .split("::")
            .next()
            .unwrap();
        assert!(
            index.contains(&format!("`{module}`")),
            "{}: spec/README.md has no row for module `{module}`",
            op.name()
        );
        assert!(
            index.contains(&format!("fixtures/{}.json", op.id())),
            "{}: spec/README.md does not name fixtures/{}.json",
            op.name(),
            op.id()
        );
    }
}
