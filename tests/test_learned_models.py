"""The learned-evidence model files: pinned checksums, and the error when they are missing."""

from __future__ import annotations

from pathlib import Path

import pytest

from worker.vision.learned import LearnedEvidence, ModelMissingError, model_dir, model_paths
from worker.vision.learned.models import ENV_MODEL_DIR, MODEL_FILES, sha256_of


def test_installed_models_match_their_pinned_sha256() -> None:
    paths = model_paths()
    for path in (paths.detection, paths.landmark):
        assert sha256_of(path) == MODEL_FILES[path.name][1]


def test_a_missing_model_raises_an_error_that_names_make_models(tmp_path: Path) -> None:
    with pytest.raises(ModelMissingError, match="make models") as raised:
        model_paths(tmp_path)
    assert "pose_detection.tflite is missing" in str(raised.value)
    with pytest.raises(ModelMissingError, match="make models"):
        LearnedEvidence(model_folder=tmp_path)


def test_a_model_that_does_not_match_its_pin_is_refused(tmp_path: Path) -> None:
    for name in MODEL_FILES:
        (tmp_path / name).write_bytes(model_paths().detection.read_bytes()[:1000])
    with pytest.raises(ModelMissingError, match="make models") as raised:
        model_paths(tmp_path)
    assert "expected" in str(raised.value)


def test_the_model_folder_follows_the_environment(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv(ENV_MODEL_DIR, str(tmp_path / "m"))
    assert model_dir() == tmp_path / "m"
    monkeypatch.delenv(ENV_MODEL_DIR)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    assert model_dir() == tmp_path / "cache" / "troupe" / "models"
