"""`python/fixture_diff.py`, the check that regenerated fixtures kept their f64 golden
values (issue 19): it must pass a copy, pass a change of float32 allowances or
exemptions only, and fail (exit 1, naming the op) when a golden value moves outside the
ops it is told may move."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys


def run_diff(repo, old, new, *extra):
    script = repo / "python" / "fixture_diff.py"
    return subprocess.run([sys.executable, str(script), str(old), str(new), *extra], capture_output=True, text=True, timeout=300)


def copy_of(fixtures_dir, tmp_path, name):
    d = tmp_path / name
    shutil.copytree(fixtures_dir, d)
    return d


def first_case(path):
    data = json.loads(path.read_text())
    return data, data["test_groups"][0]["cases"][0]


def test_a_copy_has_no_changes(repo, fixtures_dir, tmp_path):
    new = copy_of(fixtures_dir, tmp_path, "new")
    done = run_diff(repo, fixtures_dir, new)
    assert done.returncode == 0, done.stdout + done.stderr
    assert "golden values: unchanged" in done.stdout


def test_moved_allowances_and_exemptions_pass_and_are_reported(repo, fixtures_dir, tmp_path):
    new = copy_of(fixtures_dir, tmp_path, "new")
    path = new / "iou_loss.json"
    data, case = first_case(path)
    tol = case["f32_tolerance"]["iou"]["allowed"]["data"]
    tol[0] = tol[0] * 2
    case.setdefault("f32_unstable", {})["loss"] = [[0]]
    path.write_text(json.dumps(data))
    done = run_diff(repo, fixtures_dir, new)
    assert done.returncode == 0, done.stdout + done.stderr
    assert "iou_loss:" in done.stdout
    assert "iou: 1 of" in done.stdout and "median 2," in done.stdout, done.stdout


def test_a_moved_golden_value_fails_unless_allowed(repo, fixtures_dir, tmp_path):
    new = copy_of(fixtures_dir, tmp_path, "new")
    path = new / "det_loss.json"
    data, case = first_case(path)
    values = case["outputs"]["l_det"]["data"]
    values[0] = values[0] + 1e-15
    path.write_text(json.dumps(data))
    done = run_diff(repo, fixtures_dir, new)
    assert done.returncode == 1, done.stdout + done.stderr
    assert "det_loss:" in done.stdout and "NOT ALLOWED" in done.stdout, done.stdout
    assert "outputs.l_det" in done.stdout, done.stdout
    allowed = run_diff(repo, fixtures_dir, new, "--golden-may-move", "det_loss")
    assert allowed.returncode == 0, allowed.stdout + allowed.stderr
    other = run_diff(repo, fixtures_dir, new, "--golden-may-move", "iou_loss")
    assert other.returncode == 1, other.stdout


def test_a_missing_fixture_file_fails(repo, fixtures_dir, tmp_path):
    new = copy_of(fixtures_dir, tmp_path, "new")
    (new / "bev.json").unlink()
    done = run_diff(repo, fixtures_dir, new)
    assert done.returncode == 1, done.stdout
