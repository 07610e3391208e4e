"""result.glb: Khronos validator, joints read back, refined surfaces reproduced by glTF skinning,
y-up conversion, one material per person, size per person per 100 frames."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pygltflib
import pytest
from scipy.spatial.transform import Rotation

from worker.vision.export.gltf_result import (
    read_joint_tracks,
    result_gltf,
    up_to_y_rotation,
    write_result_glb,
)
from worker.vision.export.tracks_io import TracksError, person_arrays

#: Joint positions read back from result.glb vs tracks.json, metres (issue 6: 1e-5 m).
JOINT_TOL_M = 1e-5
#: glTF skinning of bind + morph target vs the refined surface, metres (float32 storage).
SURFACE_TOL_M = 1e-4
#: Rotations: orthonormality / up mapping, unit-less.
ROTATION_TOL = 1e-12
#: Synthetic bundle used (small, fast).
BUNDLE = dict(persons=2, cameras=4, frames=5, width=96, height=72, motion="hug")

REPO = Path(__file__).resolve().parents[1]
NODE_MODULES = REPO / "client" / "viewer" / "node_modules"
_DTYPES = {5121: "<u1", 5123: "<u2", 5125: "<u4", 5126: "<f4"}
_WIDTH = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT4": 16}


@pytest.fixture(scope="module")
def gt(tmp_path_factory):
    from worker.vision.export.ground_truth_tracks import ground_truth_tracks
    from worker.vision.synth.bundle_writer import SynthOptions, synthesize

    bundle = tmp_path_factory.mktemp("gltf") / "bundle"
    synthesize(bundle, SynthOptions(**BUNDLE))
    return ground_truth_tracks(bundle)


@pytest.fixture(scope="module")
def glb(gt, tmp_path_factory) -> Path:
    tracks, surfaces, templates = gt
    return write_result_glb(
        tmp_path_factory.mktemp("glb") / "result.glb", tracks, surfaces, templates
    )


def _accessor(gltf: pygltflib.GLTF2, blob: bytes, index: int) -> np.ndarray:
    """Independent reader for the tightly packed accessors the exporter writes."""
    acc = gltf.accessors[index]
    view = gltf.bufferViews[acc.bufferView]
    assert view.byteStride in (None, 0)
    n = _WIDTH[acc.type]
    start = (view.byteOffset or 0) + (acc.byteOffset or 0)
    out = np.frombuffer(blob, _DTYPES[acc.componentType], acc.count * n, start)
    return out.reshape(acc.count, n)


def _globals_at_key(gltf, blob, frame: int) -> dict[int, np.ndarray]:
    """Node world matrices at animation key ``frame`` (all nodes of the scene)."""
    anim = gltf.animations[0]
    trs = {
        i: [np.array(n.translation or [0, 0, 0.0]), np.array(n.rotation or [0, 0, 0, 1.0])]
        for i, n in enumerate(gltf.nodes)
    }
    for ch in anim.channels:
        if ch.target.path in ("translation", "rotation"):
            values = _accessor(gltf, blob, anim.samplers[ch.sampler].output)
            trs[ch.target.node][0 if ch.target.path == "translation" else 1] = values[frame]
    out: dict[int, np.ndarray] = {}

    def visit(node: int, parent: np.ndarray) -> None:
        t, q = trs[node]
        local = np.eye(4)
        local[:3, :3] = Rotation.from_quat(q).as_matrix()
        local[:3, 3] = t
        out[node] = parent @ local
        for c in gltf.nodes[node].children or []:
            visit(c, out[node])

    for root in gltf.scenes[gltf.scene].nodes:
        visit(root, np.eye(4))
    return out


def test_up_to_y_rotation_maps_up_onto_y():
    for up in ([0, 0, 1], [0, 1, 0], [0, -1, 0], [1, 0, 0], [0.3, -0.2, 0.9], [0, 0, -2]):
        C = up_to_y_rotation(up)
        assert np.abs(C @ C.T - np.eye(3)).max() < ROTATION_TOL
        assert abs(np.linalg.det(C) - 1) < ROTATION_TOL
        u = np.asarray(up, float) / np.linalg.norm(up)
        assert np.abs(C @ u - [0, 1, 0]).max() < ROTATION_TOL
    z_up = up_to_y_rotation([0, 0, 1])
    assert np.abs(z_up @ [0, 1, 0] - [0, 0, -1]).max() < ROTATION_TOL  # forward y -> -z
    with pytest.raises(TracksError):
        up_to_y_rotation([0, 0, 0])


def test_joint_positions_read_back_match_tracks(gt, glb):
    tracks, _, _ = gt
    read = read_joint_tracks(glb)
    assert sorted(read) == sorted(tracks.persons)
    for pid, joints in read.items():
        _, expected, _ = person_arrays(tracks, pid)
        assert joints.shape == expected.shape
        assert np.abs(joints - expected).max() < JOINT_TOL_M


def test_glb_is_y_up_with_joint_names_and_one_material_per_person(gt, glb):
    tracks, _, templates = gt
    gltf = pygltflib.GLTF2().load(str(glb))
    blob = gltf.binary_blob()
    G = _globals_at_key(gltf, blob, 0)
    names = {n.name: i for i, n in enumerate(gltf.nodes)}
    for pid in tracks.persons:
        head = G[names[f"{pid}_neck"]][:3, 3]
        ankle = G[names[f"{pid}_ankle_l"]][:3, 3]
        assert head[1] - ankle[1] > 1.0  # standing persons: up is +y, metres
    colors = [tuple(m.pbrMetallicRoughness.baseColorFactor) for m in gltf.materials]
    assert len(colors) == len(tracks.persons) == len(set(colors))
    assert [s.name for s in gltf.skins] == sorted(tracks.persons)
    assert len(gltf.animations) == 1
    meta = gltf.asset.extras["troupe"]
    assert meta["up"] == tracks.up
    for pid, info in meta["persons"].items():
        assert info["joint_names"] == templates[pid].skeleton.names


def test_glb_skinning_with_morph_target_gives_refined_surface(gt, glb):
    """glTF semantics, computed independently: v = sum_j w_j (G_j IBM_j)(POSITION + target_f)."""
    tracks, surfaces, _ = gt
    gltf = pygltflib.GLTF2().load(str(glb))
    blob = gltf.binary_blob()
    C = up_to_y_rotation(tracks.up)
    for f in range(len(tracks.frames)):
        G = _globals_at_key(gltf, blob, f)
        for node in gltf.nodes:
            if node.skin is None:
                continue
            skin = gltf.skins[node.skin]
            prim = gltf.meshes[node.mesh].primitives[0]
            ibm = _accessor(gltf, blob, skin.inverseBindMatrices).reshape(-1, 4, 4)
            ibm = np.swapaxes(ibm, 1, 2).astype(np.float64)  # column-major
            M = np.stack([G[j] for j in skin.joints]) @ ibm
            pos = _accessor(gltf, blob, prim.attributes.POSITION).astype(np.float64)
            pos = pos + _accessor(gltf, blob, prim.targets[f]["POSITION"])
            joints = _accessor(gltf, blob, prim.attributes.JOINTS_0).astype(np.int64)
            weights = _accessor(gltf, blob, prim.attributes.WEIGHTS_0).astype(np.float64)
            blended = np.einsum("vk,vkab->vab", weights, M[joints])
            v = np.einsum("vab,vb->va", blended[:, :3, :3], pos) + blended[:, :3, 3]
            expected = surfaces[node.name.removesuffix("_mesh")][f] @ C.T
            assert np.abs(v - expected).max() < SURFACE_TOL_M


def test_morph_weights_select_one_frame_each(gt, glb):
    tracks, _, _ = gt
    gltf = pygltflib.GLTF2().load(str(glb))
    blob = gltf.binary_blob()
    F = len(tracks.frames)
    anim = gltf.animations[0]
    weight_channels = [c for c in anim.channels if c.target.path == "weights"]
    assert len(weight_channels) == len(tracks.persons)
    for ch in weight_channels:
        sampler = anim.samplers[ch.sampler]
        times = _accessor(gltf, blob, sampler.input).ravel()
        assert np.allclose(times, [f.index / tracks.fps for f in tracks.frames])
        acc = gltf.accessors[sampler.output]
        assert acc.bufferView is None and acc.count == F * F and acc.sparse.count == F
        w = np.zeros(acc.count, np.float32)
        idx_view = gltf.bufferViews[acc.sparse.indices.bufferView]
        val_view = gltf.bufferViews[acc.sparse.values.bufferView]
        assert acc.sparse.indices.componentType == 5125
        idx = np.frombuffer(blob, "<u4", F, idx_view.byteOffset)
        w[idx] = np.frombuffer(blob, "<f4", F, val_view.byteOffset)
        assert np.array_equal(w.reshape(F, F), np.eye(F))


def test_size_per_person_per_100_frames(gt, glb, artifacts):
    """Morph targets dominate: 12 bytes per vertex per frame (recorded as an artifact)."""
    tracks, _, templates = gt
    gltf = pygltflib.GLTF2().load(str(glb))
    F = len(tracks.frames)
    per_person = {}
    for mesh in gltf.meshes:
        prim = mesh.primitives[0]
        target_bytes = sum(gltf.bufferViews[gltf.accessors[t["POSITION"]].bufferView].byteLength
                           for t in prim.targets)  # fmt: skip
        assert target_bytes == F * templates[mesh.name].n_vertices * 12
        per_person[mesh.name] = {
            "vertices": templates[mesh.name].n_vertices,
            "morph_bytes_per_100_frames": target_bytes * 100 // F,
            "file_bytes": glb.stat().st_size,
            "frames": F,
        }
    (artifacts / "result_glb_size.json").write_text(json.dumps(per_person, indent=1))


def test_bad_surfaces_are_refused(gt):
    tracks, surfaces, templates = gt
    bad = dict(surfaces)
    pid = sorted(bad)[0]
    bad[pid] = bad[pid][:, :-1]
    with pytest.raises(TracksError, match="surfaces"):
        result_gltf(tracks, bad, templates)
    with pytest.raises(TracksError, match="no template"):
        result_gltf(tracks, surfaces, {})


def _node_env() -> dict[str, str]:
    env = dict(os.environ)
    env["NODE_PATH"] = os.pathsep.join(p for p in (str(NODE_MODULES), env.get("NODE_PATH")) if p)
    return env


def _validator_missing() -> str | None:
    if shutil.which("node") is None:
        return "node is not installed"
    probe = subprocess.run(
        ["node", "-e", "require.resolve('gltf-validator')"], capture_output=True, env=_node_env()
    )
    return None if probe.returncode == 0 else "npm package gltf-validator is not installed"


def test_result_glb_passes_khronos_validator(gt, glb, tmp_path, artifacts):
    reason = _validator_missing()
    if reason is not None:
        if os.environ.get("TROUPE_REQUIRE_VALIDATOR") == "1":
            pytest.fail(f"Khronos glTF validator required but unavailable: {reason}")
        pytest.skip(reason)
    tracks, surfaces, templates = gt
    one = tracks.model_copy(update={"persons": {"p1": tracks.persons["p1"]}})
    one.frames = [f.model_copy(update={"persons": {"p1": f.persons["p1"]}}) for f in tracks.frames]
    files = [
        glb,
        write_result_glb(tmp_path / "no_surfaces.glb", tracks, {}, templates),
        write_result_glb(
            tmp_path / "one_y_up.glb", one.model_copy(update={"up": [0.0, 1.0, 0.0]}),
            {"p1": surfaces["p1"]}, templates,
        ),
    ]  # fmt: skip
    script = (
        "const v=require('gltf-validator');const fs=require('fs');"
        "v.validateBytes(new Uint8Array(fs.readFileSync(process.argv[1])))"
        ".then(r=>{console.log(JSON.stringify(r.issues));});"
    )
    report = {}
    for f in files:
        out = subprocess.run(
            ["node", "-e", script, str(f)], capture_output=True, text=True, check=True,
            env=_node_env(),
        )  # fmt: skip
        issues = json.loads(out.stdout)
        report[f.name] = issues
        errors = [m for m in issues["messages"] if m["severity"] == 0]
        assert issues["numErrors"] == 0, errors
    (artifacts / "result_glb_validator.json").write_text(json.dumps(report, indent=1))
