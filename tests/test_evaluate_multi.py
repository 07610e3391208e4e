"""`troupe eval` with several persons: labelling accuracy, identity swaps, per-person errors.

Tiny hand-made bundles: ground-truth label maps with one rectangle per person, joints.json,
and a tracks.json equal to the ground truth; the tracker's label maps are the ground truth's,
edited per test.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from api.tracks import FrameTracks, PersonFrame, PersonInfo, TracksDocument
from worker.vision.tracking.evaluate import evaluate

CAMERAS = ("cam00", "cam01", "cam02")
N_FRAMES = 4
H, W = 40, 60
JOINTS = ("pelvis", "chest")
#: Per person: the rectangle (row0, row1, col0, col1) it covers in every view (pixels).
BOXES = ((5, 25, 4, 16), (10, 35, 20, 34), (2, 30, 40, 55))
ACC_TOL = 1e-9


def _frame_id(i: int) -> str:
    return f"{i:06d}"


def _gt_labels(k: int) -> np.ndarray:
    lab = np.zeros((H, W), np.uint8)
    for p, (r0, r1, c0, c1) in enumerate(BOXES[:k]):
        lab[r0:r1, c0:c1] = p + 1
    return lab


def _write(path: Path, image: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), image)


def _bundle(root: Path, k: int, order: list[str] | None = None) -> tuple[Path, Path]:
    """A bundle with ground truth for k persons and a tracks folder with perfect tracks (in
    ``order`` of persons) and the ground-truth label maps relabelled to that order."""
    bundle, tracks = root / "bundle", root / "tracks"
    pids = [f"p{j + 1}" for j in range(k)]
    order = order or pids
    positions = {
        pid: [
            [[0.5 * j, 0.1 * f, 1.0 + 0.3 * n] for n in range(len(JOINTS))] for f in range(N_FRAMES)
        ]
        for j, pid in enumerate(pids)
    }
    gt = {
        "units": "m",
        "frames": N_FRAMES,
        "persons": {
            pid: {"joint_names": list(JOINTS), "positions": positions[pid]} for pid in pids
        },
    }
    (bundle / "ground_truth").mkdir(parents=True)
    (bundle / "ground_truth" / "joints.json").write_text(json.dumps(gt))
    lut = np.zeros(256, np.uint8)  # ground-truth label -> tracker label (place in ``order``)
    for j, pid in enumerate(pids):
        lut[j + 1] = order.index(pid) + 1
    for cam in CAMERAS:
        for f in range(N_FRAMES):
            lab = _gt_labels(k)
            _write(bundle / "ground_truth" / "labels" / cam / f"{_frame_id(f)}.png", lab)
            _write(tracks / "labels" / cam / f"{_frame_id(f)}.png", lut[lab])
    doc = TracksDocument(
        software_version="test",
        persons={
            pid: PersonInfo(
                template=f"templates/{pid}.glb",
                joint_names=list(JOINTS),
                joint_parents=[-1, 0],
                dof_names=[],
                n_vertices=0,
            )
            for pid in order
        },
        frames=[
            FrameTracks(
                index=f,
                frame=_frame_id(f),
                persons={
                    pid: PersonFrame(
                        theta=[], joints=dict(zip(JOINTS, positions[pid][f], strict=True))
                    )
                    for pid in order
                },
            )
            for f in range(N_FRAMES)
        ],
        surfaces=None,
    )
    (tracks / "tracks.json").write_text(doc.model_dump_json())
    return bundle, tracks


def _edit(tracks: Path, cam: str, f: int, change) -> None:
    path = tracks / "labels" / cam / f"{_frame_id(f)}.png"
    lab = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    _write(path, change(lab))


def test_ground_truth_against_itself(tmp_path):
    bundle, tracks = _bundle(tmp_path, 3)
    report = evaluate(bundle, tracks)
    acc = report["label_accuracy"]
    assert acc["overall"] == 1.0 and acc["mean_camera"] == 1.0
    assert acc["per_camera"] == dict.fromkeys(CAMERAS, 1.0)
    assert acc["per_frame"] == {cam: [1.0] * N_FRAMES for cam in CAMERAS}
    assert acc["pixels_scored"] == len(CAMERAS) * N_FRAMES * np.count_nonzero(_gt_labels(3))
    assert report["identity_swaps"]["count"] == 0 and report["identity_swaps"]["frames"] == []
    assert report["lost_frames"] == []
    for pid in ("p1", "p2", "p3"):
        assert report["persons"][pid]["joint_error_mm"]["max"] == 0.0
    saved = json.loads((tracks / "report.json").read_text())
    assert saved["label_accuracy"]["overall"] == 1.0
    assert (tracks / "label_accuracy_over_time.png").is_file()


def test_one_swapped_view_is_one_swap(tmp_path):
    bundle, tracks = _bundle(tmp_path, 3)
    swap = np.arange(256, dtype=np.uint8)
    swap[1], swap[2] = 2, 1
    _edit(tracks, "cam01", 2, lambda lab: swap[lab])
    report = evaluate(bundle, tracks, plots=False)
    swaps = report["identity_swaps"]
    assert swaps["count"] == 1 and swaps["frames"] == [2]
    (view,) = swaps["views"]
    assert view["camera"] == "cam01" and view["frame"] == 2 and view["frame_id"] == "000002"
    assert view["assignment"] == {"p1": "p2", "p2": "p1", "p3": "p3"}
    # The swapped view's persons 1 and 2 are all wrong; everything else is right.
    gt = _gt_labels(3)
    wrong = np.count_nonzero((gt == 1) | (gt == 2))
    total = len(CAMERAS) * N_FRAMES * np.count_nonzero(gt)
    acc = report["label_accuracy"]
    assert abs(acc["overall"] - (1 - wrong / total)) < ACC_TOL
    assert abs(acc["per_frame"]["cam01"][2] - (1 - wrong / np.count_nonzero(gt))) < ACC_TOL


def test_known_fraction_mislabelled(tmp_path):
    bundle, tracks = _bundle(tmp_path, 2)
    gt = _gt_labels(2)
    rng = np.random.default_rng(3)
    # cam00 frame 1: 37 pixels of person 1 given to person 2, 11 of person 2 to background.
    p1 = np.argwhere(gt == 1)[rng.choice(np.count_nonzero(gt == 1), 37, replace=False)]
    p2 = np.argwhere(gt == 2)[rng.choice(np.count_nonzero(gt == 2), 11, replace=False)]

    def change(lab):
        lab = lab.copy()
        lab[p1[:, 0], p1[:, 1]] = 2
        lab[p2[:, 0], p2[:, 1]] = 0
        lab[0, 0] = 1  # a background pixel labelled: not scored (foreground = truth > 0)
        return lab

    _edit(tracks, "cam00", 1, change)
    report = evaluate(bundle, tracks, plots=False)
    acc = report["label_accuracy"]
    fg = np.count_nonzero(gt)
    per_cam = 1 - 48 / (N_FRAMES * fg)
    assert abs(acc["per_camera"]["cam00"] - per_cam) < ACC_TOL
    assert acc["per_camera"]["cam01"] == 1.0 and acc["per_camera"]["cam02"] == 1.0
    assert abs(acc["overall"] - (1 - 48 / (len(CAMERAS) * N_FRAMES * fg))) < ACC_TOL
    assert abs(acc["mean_camera"] - (per_cam + 2) / 3) < ACC_TOL
    assert acc["worst_camera"]["camera"] == "cam00"
    assert abs(acc["per_frame"]["cam00"][1] - (1 - 48 / fg)) < ACC_TOL
    assert report["identity_swaps"]["count"] == 0


def test_tracker_label_order_follows_tracks_json(tmp_path):
    # tracks.json lists p2 before p1: the tracker's label 1 is p2.
    bundle, tracks = _bundle(tmp_path, 2, order=["p2", "p1"])
    report = evaluate(bundle, tracks, plots=False)
    assert report["label_accuracy"]["overall"] == 1.0
    assert report["identity_swaps"]["count"] == 0


def test_single_person_is_scored_as_silhouette_coverage(tmp_path):
    bundle, tracks = _bundle(tmp_path, 1)
    gt = _gt_labels(1)
    _edit(tracks, "cam02", 0, lambda lab: np.where(np.arange(W) < 10, lab, 0).astype(np.uint8))
    report = evaluate(bundle, tracks, plots=False)
    missed = np.count_nonzero(gt[:, 10:])
    total = len(CAMERAS) * N_FRAMES * np.count_nonzero(gt)
    assert abs(report["label_accuracy"]["overall"] - (1 - missed / total)) < ACC_TOL
    assert report["identity_swaps"]["count"] == 0


def test_without_label_maps_the_entries_are_null(tmp_path):
    bundle, tracks = _bundle(tmp_path, 2)
    shutil.rmtree(tracks / "labels")
    report = evaluate(bundle, tracks, plots=False)
    assert report["label_accuracy"] is None and report["identity_swaps"] is None
    assert "p2" in report["persons"]


def test_missing_label_map_is_an_error(tmp_path):
    from worker.vision.tracking.evaluate import EvaluationError

    bundle, tracks = _bundle(tmp_path, 2)
    (tracks / "labels" / "cam01" / "000003.png").unlink()
    with pytest.raises(EvaluationError, match="cam01"):
        evaluate(bundle, tracks, plots=False)


def test_cli_prints_accuracy_and_swaps(tmp_path):
    from worker.cli.main import app

    bundle, tracks = _bundle(tmp_path, 3)
    result = CliRunner().invoke(app, ["eval", str(bundle), str(tracks)])
    assert result.exit_code == 0, result.output
    assert "label accuracy: 100.00 % overall" in result.output
    assert "identity swaps: 0 views" in result.output
    assert "p3: joint error mm mean 0.0" in result.output


def _rename_tracked(tracks: Path, names: dict[str, str]) -> None:
    """Rename the persons of tracks.json (as persons found automatically are named)."""
    doc = json.loads((tracks / "tracks.json").read_text())
    doc["persons"] = {names[p]: v for p, v in doc["persons"].items()}
    for f in doc["frames"]:
        f["persons"] = {names[p]: v for p, v in f["persons"].items()}
    (tracks / "tracks.json").write_text(json.dumps(doc))


def test_nearest_match_pairs_persons_found_automatically(tmp_path):
    bundle, tracks = _bundle(tmp_path, 3)
    _rename_tracked(tracks, {"p1": "p2", "p2": "p3", "p3": "p1"})
    by_id = evaluate(bundle, tracks, plots=False)
    assert by_id["joint_error_mm"]["mean"] > 100.0  # persons 0.5 m apart, compared crosswise
    report = evaluate(bundle, tracks, plots=False, match="nearest")
    assert report["joint_error_mm"]["max"] == 0.0
    assert {p: e["ground_truth_person"] for p, e in report["persons"].items()} == {
        "p2": "p1",
        "p3": "p2",
        "p1": "p3",
    }
    assert report["label_accuracy"]["overall"] == 1.0
    assert report["identity_swaps"]["count"] == 0


def test_unknown_match_rule_is_refused(tmp_path):
    bundle, tracks = _bundle(tmp_path, 2)
    with pytest.raises(Exception, match="match must be"):
        evaluate(bundle, tracks, plots=False, match="closest")
