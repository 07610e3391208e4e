"""Real frames and one shared learned-evidence stage for the tests of worker.vision.learned.

The Pose2Sim Demo_MultiPerson videos (4 views, 1088x1920 portrait, 2 performers) are found
through :func:`pose2sim_videos`, the one place that knows where the test data lies.
"""

from __future__ import annotations

from functools import cache
from pathlib import Path

import cv2
import numpy as np
from testdata_files import find_testdata

from worker.vision.learned import LearnedEvidence

CAMERAS = ("cam01", "cam02", "cam03", "cam04")
POSE2SIM_VIDEOS = Path("perfanalytics__pose2sim/Pose2Sim/Demo_MultiPerson/videos")


def pose2sim_videos() -> dict[str, Path]:
    """Camera -> video file of Pose2Sim's Demo_MultiPerson (tests/data)."""
    return {cam: find_testdata(POSE2SIM_VIDEOS / f"{cam}.mp4") for cam in CAMERAS}


@cache
def pose2sim_frames(count: int = 2) -> tuple[dict[str, np.ndarray], ...]:
    """The first ``count`` frames of every view: a tuple of camera -> RGB uint8 image."""
    frames: list[dict[str, np.ndarray]] = [{} for _ in range(count)]
    for cam, path in pose2sim_videos().items():
        capture = cv2.VideoCapture(str(path))
        try:
            for i in range(count):
                ok, bgr = capture.read()
                assert ok, f"cannot read frame {i} of {path}"
                frames[i][cam] = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
        finally:
            capture.release()
    return tuple(frames)


@cache
def pose2sim_frame(index: int) -> dict[str, np.ndarray]:
    """Frame ``index`` (0-99) of every view: camera -> RGB uint8 image."""
    frame: dict[str, np.ndarray] = {}
    for cam, path in pose2sim_videos().items():
        capture = cv2.VideoCapture(str(path))
        try:
            capture.set(cv2.CAP_PROP_POS_FRAMES, index)
            ok, bgr = capture.read()
            assert ok, f"cannot read frame {index} of {path}"
            frame[cam] = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
        finally:
            capture.release()
    return frame


@cache
def shared_stage() -> LearnedEvidence:
    """One stage (default settings) for all the tests; its cache holds the last frames."""
    return LearnedEvidence()


def box_iou(a: tuple[float, ...], b: tuple[float, ...]) -> float:
    """IoU of two ``(x0, y0, x1, y1)`` boxes."""
    w = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    h = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = w * h
    area = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1])
    return inter / (area - inter)


def inside(points: np.ndarray, box: tuple[float, ...]) -> np.ndarray:
    """Which of ``points`` (n, 2) lie in ``box`` ``(x0, y0, x1, y1)``; shape (n,) bool."""
    x, y = points[:, 0], points[:, 1]
    return (x >= box[0]) & (x <= box[2]) & (y >= box[1]) & (y <= box[3])


POSE2SIM_CALIBRATION = Path(
    "perfanalytics__pose2sim/Pose2Sim/Demo_MultiPerson/calibration/Calib.qca.txt"
)


def pose2sim_calibration():
    """The Qualisys calibration of the Demo_MultiPerson views (``Calibration``)."""
    from worker.vision.calibration import read_calibration

    return read_calibration(find_testdata(POSE2SIM_CALIBRATION))


def pose2sim_bundle(root: Path, count: int = 1, first: int = 0) -> Path:
    """A bundle of ``count`` Pose2Sim frames from frame ``first`` on at ``root``
    (cameras/<cam>/<frame>.png numbered from 0, calibration.json, no plate, no masks): what a
    short upload of that footage gives."""
    from worker.vision.calibration import read_calibration, write_calibration_json

    if first == 0:
        frames = pose2sim_frames(max(count, 2))[:count]
    else:
        frames = tuple(pose2sim_frame(first + i) for i in range(count))
    for i, frame in enumerate(frames):
        for cam, rgb in frame.items():
            folder = root / "cameras" / cam
            folder.mkdir(parents=True, exist_ok=True)
            cv2.imwrite(str(folder / f"{i:06d}.png"), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    write_calibration_json(read_calibration(find_testdata(POSE2SIM_CALIBRATION)), root)
    return root
