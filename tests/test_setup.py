"""Project set-up: Makefile targets, .ci/run, README opening (the docker files: test_docker.py)."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]

MAKE_TIMEOUT_S = 60.0
"""Upper bound for one `make` call in these tests, seconds (a hang guard, not a timing test)."""

README_OPENING = (
    "```\n"
    "make run    # sets everything up, then runs the demo\n"
    "make test   # sets everything up, then runs the tests\n"
    "```\n"
)

OPEN3D_APT_PACKAGES = ("libusb-1.0-0", "libgl1", "libgomp1", "libegl1")


def _make_test_with_stub_pytest(exit_code: int) -> subprocess.CompletedProcess[str]:
    """`make test` with setup skipped (-o) and pytest / ruff / mypy replaced by stubs."""
    stub = f"{sys.executable} -c 'import sys; sys.exit({exit_code})'"
    return subprocess.run(
        [
            "make",
            "-o",
            "setup",
            "test",
            f"PYTEST={stub}",
            "RUFF=true",
            "MYPY=true",
        ],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=MAKE_TIMEOUT_S,
        env={k: v for k, v in os.environ.items() if not k.startswith("MAKE")},
    )


needs_make = pytest.mark.skipif(shutil.which("make") is None, reason="make not installed")


@needs_make
def test_make_test_fails_when_pytest_collects_nothing() -> None:
    result = _make_test_with_stub_pytest(5)
    assert result.returncode != 0
    assert "collected no tests" in result.stderr


@needs_make
@pytest.mark.parametrize(("code", "ok"), [(0, True), (1, False)])
def test_make_test_passes_pytest_result_through(code: int, ok: bool) -> None:
    result = _make_test_with_stub_pytest(code)
    assert (result.returncode == 0) is ok, result.stdout + result.stderr


@needs_make
def test_make_setup_is_a_no_op_dry_run_on_a_set_up_machine() -> None:
    # On a machine where `make setup` has run, a dry run of the venv and install steps
    # plans nothing (the stamp is newer than pyproject.toml).
    stamp = REPO / ".venv" / ".installed-stamp"
    if not stamp.is_file() or stamp.stat().st_mtime < (REPO / "pyproject.toml").stat().st_mtime:
        pytest.skip("make setup has not run on this checkout")
    result = subprocess.run(
        ["make", "-n", ".venv/.installed-stamp"],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=MAKE_TIMEOUT_S,
        env={k: v for k, v in os.environ.items() if not k.startswith("MAKE")},
    )
    assert result.returncode == 0
    assert "pip install" not in result.stdout
    assert "-m venv" not in result.stdout


def test_makefile_has_the_documented_targets_and_apt_packages() -> None:
    text = (REPO / "Makefile").read_text()
    for target in ("setup", "test", "run", "bench", "clean"):
        assert f"\n{target}:" in text, target
    for package in OPEN3D_APT_PACKAGES:
        assert package in text


def test_ci_run_is_make_test() -> None:
    path = REPO / ".ci" / "run"
    text = path.read_text()
    assert text.startswith("#!/usr/bin/env bash\n")
    assert "set -euo pipefail" in text
    commands = [
        line.strip()
        for line in text.splitlines()
        if line.strip() and not line.lstrip().startswith("#")
    ]
    assert commands[-1] == "make test"
    # The one thing CI adds: the tests needing ../shared/testdata fail instead of skipping.
    assert "export TROUPE_REQUIRE_TESTDATA=1" in commands
    assert os.access(path, os.X_OK)


def test_readme_opens_with_make_run_and_make_test() -> None:
    text = (REPO / "README.md").read_text()
    assert text.startswith(README_OPENING)
    assert "## Benchmarks" in text
