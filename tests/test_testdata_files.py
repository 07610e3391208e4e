"""The third-party test-data lookup: where each file is found, and skip / fail when absent."""

from __future__ import annotations

from pathlib import Path

import pytest
import testdata_files
from testdata_files import REQUIRE_ENV, SHARED_ONLY, TESTS_DATA, find_testdata, locate_testdata

XBOT = next(p for p in SHARED_ONLY if p.endswith("Xbot.glb"))
STUDIO_FILE = "zhu-lebin__trackmesh_gui/extri.yml"
LICENSED = "sbtron__glTF-Sample-Models/2.0/RiggedSimple/glTF-Binary/RiggedSimple.glb"


@pytest.fixture
def no_shared(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """``../shared/testdata`` points at a folder that does not exist (a bare clone)."""
    missing = tmp_path / "shared" / "testdata"
    monkeypatch.setattr(testdata_files, "SHARED_TESTDATA", missing)
    monkeypatch.delenv(REQUIRE_ENV, raising=False)
    return missing


def test_licensed_files_are_committed_in_tests_data() -> None:
    assert find_testdata(LICENSED) == TESTS_DATA / LICENSED
    assert (TESTS_DATA / "SOURCES.md").is_file()


def test_unlicensed_files_live_in_shared_only(no_shared: Path) -> None:
    assert locate_testdata(XBOT) == no_shared / XBOT
    assert locate_testdata(STUDIO_FILE) == no_shared / STUDIO_FILE  # under a SHARED_ONLY folder
    for rel in SHARED_ONLY:
        assert not (TESTS_DATA / rel).exists(), rel


def test_absent_unlicensed_file_skips_with_the_reason(no_shared: Path) -> None:
    with pytest.raises(pytest.skip.Exception, match=r"Xbot\.glb has no redistribution licence"):
        find_testdata(XBOT)
    with pytest.raises(pytest.skip.Exception, match=r"which is absent"):
        find_testdata(STUDIO_FILE)


def test_absent_unlicensed_file_fails_when_required(
    no_shared: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv(REQUIRE_ENV, "1")
    with pytest.raises(pytest.fail.Exception, match=rf"{REQUIRE_ENV}=1 requires it"):
        find_testdata(XBOT)


def test_missing_committed_file_always_fails(no_shared: Path) -> None:
    with pytest.raises(pytest.fail.Exception, match=r"committed with the repository"):
        find_testdata("sbtron__glTF-Sample-Models/2.0/NoSuchModel/model.glb")
