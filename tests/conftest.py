"""Shared fixtures: the third-party test data (``testdata_files.py``) and the artifacts folder."""

from __future__ import annotations

from pathlib import Path

import pytest
from testdata_files import TestData, testdata_path

REPO_ROOT = Path(__file__).resolve().parents[1]
ARTIFACTS = REPO_ROOT / "tests" / "artifacts"


@pytest.fixture(scope="session")
def testdata() -> TestData:
    """``testdata("ORIGIN/path")``: that third-party file or folder, from ``tests/data`` or
    (no licence) ``../shared/testdata``; skips the test when an unlicensed one is absent
    (``testdata_files.testdata_path``)."""
    return testdata_path


@pytest.fixture(scope="session")
def artifacts() -> Path:
    """Folder for images and files that tests keep for people to look at."""
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    return ARTIFACTS
