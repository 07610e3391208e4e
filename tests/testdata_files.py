"""Where the third-party test files are, and what a test does when one is absent.

Every file keeps the path it has under ``ORIGIN/`` in its source repository (``ORIGIN`` is
``owner__repo``), so a test names it the same way wherever it lives:

- files whose licence allows redistribution are committed in ``tests/data/`` (their sources,
  licences and attributions: ``tests/data/SOURCES.md``);
- files without a licence (``SHARED_ONLY``) are never committed; they are read from
  ``../shared/testdata`` beside the repository, when that folder is there.

``find_testdata`` is the one lookup. A test that needs a ``SHARED_ONLY`` file skips, naming
the file and why it is not in the repository, when ``../shared/testdata`` lacks it; with
``TROUPE_REQUIRE_TESTDATA=1`` (``.ci/run`` sets it) it fails instead. A missing file of
``tests/data/`` always fails: it belongs to the repository.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]
TESTS_DATA = REPO_ROOT / "tests" / "data"
"""The committed third-party files (licences allow redistribution)."""
SHARED_TESTDATA = REPO_ROOT.parent / "shared" / "testdata"
"""The files without a licence, beside the repository (absent in a bare clone)."""
REQUIRE_ENV = "TROUPE_REQUIRE_TESTDATA"
"""Set to 1 to turn a skip for an absent ``SHARED_ONLY`` file into a failure."""

SHARED_ONLY: dict[str, str] = {
    "beemsoft__webxr-handtracking-playground/public/src/demo/dance/models/gltf/Xbot.glb": (
        "the Mixamo X Bot model; its repository states no licence"
    ),
    "zhu-lebin__trackmesh_gui": "the trackmesh_gui studio files; their repository states no licence",
}
"""Paths (a file, or a folder and everything under it) read from ``../shared/testdata`` only:
{path: why it has no redistribution licence}."""


FindTestdata = Callable[[str | Path], Path]
"""Type of the ``testdata`` fixture (``find_testdata``)."""


def _shared_only_reason(rel: Path) -> str | None:
    for prefix, why in SHARED_ONLY.items():
        if rel == Path(prefix) or Path(prefix) in rel.parents:
            return why
    return None


def locate_testdata(rel: str | Path) -> Path:
    """Where the file or folder ``rel`` (``ORIGIN/path``) lives, whether it is there or not:
    ``../shared/testdata/rel`` for a ``SHARED_ONLY`` path, else ``tests/data/rel``."""
    rel = Path(rel)
    root = SHARED_TESTDATA if _shared_only_reason(rel) is not None else TESTS_DATA
    return root / rel


def find_testdata(rel: str | Path) -> Path:
    """The file or folder ``rel`` (``ORIGIN/path``) of the third-party test data.

    Skips the calling test when a ``SHARED_ONLY`` path is absent (fails instead under
    ``TROUPE_REQUIRE_TESTDATA=1``); fails when a ``tests/data`` path is absent."""
    rel = Path(rel)
    path = locate_testdata(rel)
    if path.exists():
        return path
    why = _shared_only_reason(rel)
    if why is None:
        pytest.fail(
            f"tests/data/{rel.as_posix()} is missing: it is committed with the repository "
            "(see tests/data/SOURCES.md)",
            pytrace=False,
        )
    where = "which is absent" if not SHARED_TESTDATA.is_dir() else "which lacks it"
    reason = (
        f"{rel.name} has no redistribution licence ({why}); it is read from "
        f"../shared/testdata ({SHARED_TESTDATA}), {where}"
    )
    if os.environ.get(REQUIRE_ENV) == "1":
        pytest.fail(f"{reason}; {REQUIRE_ENV}=1 requires it", pytrace=False)
    pytest.skip(reason)
