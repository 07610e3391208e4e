"""The model files of the learned evidence: where they are, their pinned checksums, their setup.

The files are MediaPipe's BlazePose models (Apache-2.0), shipped as plain files inside the
``mediapipe`` 0.10.21 wheel on PyPI (later wheels no longer carry them):

* ``pose_detection.tflite``: the person detector (input 1x224x224x3, outputs 1x2254x12 box and
  keypoint regressors and 1x2254x1 score logits);
* ``pose_landmark_full.tflite``: the landmark model (input 1x256x256x3, outputs 39 landmarks x
  (x, y, z, visibility, presence), a pose-presence score, a 256x256 segmentation, a 64x64x39
  heatmap and 117 world coordinates).

``make models`` (run by ``make setup``) calls ``python -m worker.vision.learned``: it
fetches the wheel with the ordinary pip client, extracts the two files, checks them against
the sha256 sums pinned below and stores them in the model folder. Nothing is downloaded at
run time: :func:`model_paths` raises :class:`ModelMissingError`, naming ``make models``, when a
file is absent or does not match.

The model folder is ``$TROUPE_MODEL_DIR`` when set, else ``${XDG_CACHE_HOME:-~/.cache}/troupe/models``.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import sys
import tempfile
import zipfile
from dataclasses import dataclass
from pathlib import Path

#: The wheel the files come from (the pip requirement and where in it each file lies).
WHEEL_REQUIREMENT = "mediapipe==0.10.21"
WHEEL_PLATFORM = "manylinux_2_28_x86_64"
WHEEL_PYTHON = "3.11"

#: File name -> (path inside the wheel, sha256 of the file).
MODEL_FILES: dict[str, tuple[str, str]] = {
    "pose_detection.tflite": (
        "mediapipe/modules/pose_detection/pose_detection.tflite",
        "9ba9dd3d42efaaba86b4ff0122b06f29c4122e756b329d89dca1e297fd8f866c",
    ),
    "pose_landmark_full.tflite": (
        "mediapipe/modules/pose_landmark/pose_landmark_full.tflite",
        "e9a5c5cb17f736fafd4c2ec1da3b3d331d6edbe8a0d32395855aeb2cdfd64b9f",
    ),
}

ENV_MODEL_DIR = "TROUPE_MODEL_DIR"
SETUP_COMMAND = "make models"


class ModelMissingError(FileNotFoundError):
    """A model file is absent or its checksum does not match the pinned one."""


@dataclass(frozen=True)
class ModelPaths:
    """Checked paths of the model files."""

    detection: Path
    landmark: Path


def model_dir() -> Path:
    """The model folder: ``$TROUPE_MODEL_DIR``, else ``${XDG_CACHE_HOME:-~/.cache}/troupe/models``."""
    env = os.environ.get(ENV_MODEL_DIR)
    if env:
        return Path(env).expanduser()
    cache = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(cache).expanduser() / "troupe" / "models"


def sha256_of(path: Path) -> str:
    """Hex sha256 of a file's bytes."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()


def _check(path: Path, expected: str) -> str | None:
    """Why ``path`` is not the pinned file, or None when it is."""
    if not path.is_file():
        return f"{path} is missing"
    actual = sha256_of(path)
    if actual != expected:
        return f"{path} has sha256 {actual}, expected {expected}"
    return None


def model_paths(folder: Path | None = None) -> ModelPaths:
    """The checked model files in ``folder`` (default :func:`model_dir`).

    Raises :class:`ModelMissingError` naming ``make models`` when a file is absent or differs
    from its pinned sha256.
    """
    folder = model_dir() if folder is None else Path(folder)
    problems = [
        problem
        for name, (_, sha) in MODEL_FILES.items()
        if (problem := _check(folder / name, sha)) is not None
    ]
    if problems:
        raise ModelMissingError(
            "learned-evidence models not installed: "
            + "; ".join(problems)
            + f". Run `{SETUP_COMMAND}` (it fetches them into {folder}; "
            f"set {ENV_MODEL_DIR} to use another folder)."
        )
    return ModelPaths(
        detection=folder / "pose_detection.tflite",
        landmark=folder / "pose_landmark_full.tflite",
    )


def install_models(folder: Path | None = None) -> Path:
    """Fetch the pinned model files into ``folder`` (default :func:`model_dir`); idempotent.

    Does nothing when every file is there and matches. Otherwise downloads the wheel with
    ``pip download`` (no dependencies, binary only), extracts the files, checks their sha256
    and moves them into place (readable by everyone: the service may run as another user).
    Returns the folder.
    """
    folder = model_dir() if folder is None else Path(folder)
    wanted = {n: v for n, v in MODEL_FILES.items() if _check(folder / n, v[1]) is not None}
    if not wanted:
        return folder
    folder.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="troupe-models-") as tmp:
        subprocess.run(
            [
                sys.executable,
                "-m",
                "pip",
                "download",
                "--quiet",
                "--no-deps",
                "--only-binary=:all:",
                "--python-version",
                WHEEL_PYTHON,
                "--platform",
                WHEEL_PLATFORM,
                WHEEL_REQUIREMENT,
                "-d",
                tmp,
            ],
            check=True,
        )
        wheels = sorted(Path(tmp).glob("mediapipe-*.whl"))
        if not wheels:
            raise ModelMissingError(f"pip download of {WHEEL_REQUIREMENT} gave no wheel")
        with zipfile.ZipFile(wheels[0]) as wheel:
            for name, (member, sha) in wanted.items():
                staged = Path(tmp) / name
                with wheel.open(member) as src, open(staged, "wb") as dst:
                    shutil.copyfileobj(src, dst)
                problem = _check(staged, sha)
                if problem is not None:
                    raise ModelMissingError(f"the wheel's {member}: {problem}")
                staged.chmod(0o644)
                shutil.move(str(staged), folder / name)
    folder.chmod(folder.stat().st_mode | 0o755)
    return folder


def main() -> None:
    """``python -m worker.vision.learned``: install the models, print the folder."""
    folder = install_models()
    model_paths(folder)
    print(f"models: {', '.join(MODEL_FILES)} in {folder}")
