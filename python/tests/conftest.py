"""Shared paths for the Python suite: the repository, the fixtures, the liga-ref binary."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO / "python"))


@pytest.fixture(scope="session")
def repo() -> Path:
    return REPO


@pytest.fixture(scope="session")
def fixtures_dir() -> Path:
    return REPO / "fixtures"


@pytest.fixture(scope="session")
def liga_ref_bin() -> Path:
    """The liga-ref binary: $LIGA_REF_BIN, else target/release, else target/debug."""
    env = os.environ.get("LIGA_REF_BIN")
    candidates = [Path(env)] if env else [REPO / "target" / "release" / "liga-ref", REPO / "target" / "debug" / "liga-ref"]
    for c in candidates:
        if c.is_file():
            return c
    raise FileNotFoundError(f"liga-ref binary not found (tried {candidates}); run `cargo build --release` first")


@pytest.fixture(scope="session")
def run_liga_ref(liga_ref_bin):
    def run(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run([str(liga_ref_bin), *args], cwd=REPO, capture_output=True, text=True, timeout=600)

    return run


def pytest_configure(config):
    config.addinivalue_line(
        "markers",
        "paper_size: compare runs on paper-size scenes (seeds 1-20; minutes, not seconds); "
        "skipped unless LIGA_REF_PAPER_SIZE=1",
    )


def pytest_collection_modifyitems(config, items):
    if os.environ.get("LIGA_REF_PAPER_SIZE") == "1":
        return
    skip = pytest.mark.skip(reason="paper-size seeds 1-20: set LIGA_REF_PAPER_SIZE=1 to run them")
    for item in items:
        if "paper_size" in item.keywords:
            item.add_marker(skip)
