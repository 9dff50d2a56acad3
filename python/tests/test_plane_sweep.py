"""Eq. 1 from the outside: load every fixture, run an independent vectorised NumPy
plane sweep on the golden inputs, and let `liga-ref verify` judge it (and a perturbed
copy of it)."""

import json

import numpy as np
import pytest

import plane_sweep_numpy as ps
from liga_ref_fixtures import FixtureError, load_fixture, load_suite, write_candidate


def plane_sweep_fixture(fixtures_dir):
    (fixture,) = [f for f in load_suite(fixtures_dir) if f.op == "plane_sweep"]
    return fixture


def numpy_results(fixture):
    results = []
    for group, case in fixture.cases():
        i = case.inputs
        volume = ps.forward(group.params, i["feat_left"], i["feat_right"], i["focal_baseline"])
        d_left, d_right = ps.backward(group.params, i["feat_left"], i["feat_right"], i["focal_baseline"], case.cotangents["d_volume"])
        results.append({"id": case.id, "outputs": {"volume": volume}, "gradients": {"d_feat_left": d_left, "d_feat_right": d_right}})
    return results


def test_every_fixture_loads_with_its_manifest_digest(fixtures_dir):
    suite = load_suite(fixtures_dir)
    assert suite, "the suite is empty"
    for fixture in suite:
        cases = list(fixture.cases())
        assert cases
        for _, case in cases:
            assert case.flags and all(flag in fixture.notes for flag in case.flags)
            for part in (case.inputs, case.outputs, case.cotangents, case.gradients):
                for array in part.values():
                    assert array.dtype == np.float64


def test_numpy_plane_sweep_agrees_with_the_fixtures(fixtures_dir):
    fixture = plane_sweep_fixture(fixtures_dir)
    for (group, case), result in zip(fixture.cases(), numpy_results(fixture)):
        for part, tol in (("outputs", group.tolerance), ("gradients", group.gradient_tolerance)):
            for name, got in result[part].items():
                expected = getattr(case, part)[name]
                assert got.shape == expected.shape, (case.id, name)
                np.testing.assert_allclose(got, expected, rtol=tol["rtol"], atol=tol["atol"], err_msg=f"case {case.id} {name}")


def test_verify_accepts_the_numpy_candidate(fixtures_dir, tmp_path, run_liga_ref):
    fixture = plane_sweep_fixture(fixtures_dir)
    write_candidate(tmp_path, "plane_sweep", "numpy vectorised (python/plane_sweep_numpy.py)", numpy_results(fixture))
    done = run_liga_ref("verify", "--candidate", str(tmp_path), "--op", "plane_sweep")
    assert done.returncode == 0, done.stdout + done.stderr
    n = sum(1 for _ in fixture.cases())
    assert f"{n} of {n} cases passed" in done.stdout, done.stdout


@pytest.mark.parametrize("case_id, part, name", [(5, "outputs", "volume"), (11, "gradients", "d_feat_right")])
def test_verify_rejects_a_perturbed_candidate_and_names_the_case(fixtures_dir, tmp_path, run_liga_ref, case_id, part, name):
    fixture = plane_sweep_fixture(fixtures_dir)
    results = numpy_results(fixture)
    target = next(r for r in results if r["id"] == case_id)
    perturbed = target[part][name].copy()
    flat = perturbed.reshape(-1)
    flat[np.argmax(np.abs(flat))] *= 1.0 + 1e-8
    target[part][name] = perturbed
    write_candidate(tmp_path, "plane_sweep", "numpy, perturbed", results)
    done = run_liga_ref("verify", "--candidate", str(tmp_path), "--op", "plane_sweep")
    assert done.returncode == 1, done.stdout + done.stderr
    assert f"FAIL plane_sweep case {case_id} " in done.stdout, done.stdout
    failing = [line for line in done.stdout.splitlines() if line.startswith("FAIL")]
    assert len(failing) == 1, done.stdout


def test_loader_rejects_an_unknown_schema_version(fixtures_dir, tmp_path):
    doc = json.loads((fixtures_dir / "plane_sweep.json").read_text())
    doc["schema_version"] = 3
    bad = tmp_path / "plane_sweep.json"
    bad.write_text(json.dumps(doc))
    with pytest.raises(FixtureError, match="version 3"):
        load_fixture(bad)


def test_verify_rejects_an_unknown_candidate_schema_version(fixtures_dir, tmp_path, run_liga_ref):
    fixture = plane_sweep_fixture(fixtures_dir)
    path = write_candidate(tmp_path, "plane_sweep", "numpy", numpy_results(fixture))
    doc = json.loads(path.read_text())
    doc["schema_version"] = 7
    path.write_text(json.dumps(doc))
    done = run_liga_ref("verify", "--candidate", str(tmp_path), "--op", "plane_sweep")
    assert done.returncode == 2, done.stdout + done.stderr
    assert "schema" in done.stderr and "7" in done.stderr
