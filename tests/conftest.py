"""Shared fixtures: the third-party test data (``testdata_files.py``) and the artifacts folder."""

from __future__ import annotations

from pathlib import Path

import pytest
from testdata_files import FindTestdata, find_testdata

REPO_ROOT = Path(__file__).resolve().parents[1]
ARTIFACTS = REPO_ROOT / "tests" / "artifacts"


@pytest.fixture(scope="session")
def testdata() -> FindTestdata:
    """``testdata("ORIGIN/path")``: that third-party file or folder, from ``tests/data`` or
    (no licence) ``../shared/testdata``; skips the test when an unlicensed one is absent
    (``testdata_files.find_testdata``)."""
    return find_testdata


@pytest.fixture(scope="session")
def artifacts() -> Path:
    """Folder for images and files that tests keep for people to look at."""
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    return ARTIFACTS
