"""Rigged glTF templates: loading real skins, posing them with their own animations, and the
.glb writer's round trip (worker.vision.body.gltf_template, worker.vision.body.gltf_writer).

The reference skinning here is written independently of the loader: its own accessor reader,
its own quaternion and node-hierarchy code, jointMatrix_j = G_j @ IBM_j and
v' = sum_k w_k jointMatrix_{j_k} v (weights divided by their sum, as the loader does).
"""

from __future__ import annotations

import base64
import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pygltflib
import pytest
import trimesh

from worker.vision.body.gltf_template import (
    GltfTemplateError,
    angles_for_axes,
    joint_transforms_from_rig,
    load_rig,
    load_template,
    pose_from_rig_globals,
    pose_residual_m,
    rig_pose_to_theta,
    sample_channel,
    template_from_rig,
)
from worker.vision.body.gltf_writer import (
    GltfWriteError,
    template_glb_bytes,
    top_weights,
    write_template_glb,
)
from worker.vision.body.human_skeleton import BODY_PARTS, human_skeleton, part_of_joint_indices
from worker.vision.body.template import BodyTemplate
from worker.vision.body.twists import rigid_transform

#: Posed vertices vs glTF skinning of the same frame (the issue's figure), metres.
VERTEX_TOL_M = 1e-6
#: Entries of 4x4 joint transforms (rotation parts dimensionless, translations metres).
TRANSFORM_TOL = 1e-6
#: Values that both sides compute in float64 from the same float32 data.
EXACT_TOL = 1e-9
#: Write -> load round trip: float32 storage of positions, weights and matrices (metres / 1).
ROUND_TRIP_TOL = 1e-6
#: Keyframe times of a sampler reproduce its keys up to this (file units).
SAMPLER_TOL = 1e-9
#: scipy Slerp vs the glTF formula (arccos near 1 keeps about half the digits), quaternion units.
SLERP_TOL = 1e-7

SAMPLES = Path("sbtron__glTF-Sample-Models/2.0")
MODELS = {
    "CesiumMan.glb": SAMPLES / "CesiumMan/glTF-Binary/CesiumMan.glb",
    "CesiumMan.gltf": SAMPLES / "CesiumMan/glTF/CesiumMan.gltf",
    "RiggedFigure": SAMPLES / "RiggedFigure/glTF-Binary/RiggedFigure.glb",
    "RiggedSimple": SAMPLES / "RiggedSimple/glTF-Binary/RiggedSimple.glb",
    "XBot": Path(
        "beemsoft__webxr-handtracking-playground/public/src/demo/dance/models/gltf/Xbot.glb"
    ),
}
#: Animations checked per model (X Bot has 7; three keep the test fast).
ANIMATIONS = {"XBot": ("agree", "walk", "sneak_pose")}
#: Times per animation at which poses are compared (spread over the keyframe range).
N_TIMES = 5
#: Measured (all keyframe ranges, 11 times each): non-root joints translated by the keys make
#: twist posing differ from glTF skinning by CesiumMan 4.0e-3 m, RiggedFigure 1.9e-6 m,
#: X Bot agree/headShake/idle/run/walk 0.7-1.0e-6 m (exporter noise of 6e-5 cm in
#: translation keys), X Bot sad_pose 2.7e-3 m and sneak_pose 3.7e-2 m; RiggedSimple 4e-15 m.


# --------------------------------------------------------------------------- independent glTF
class Reference:
    """A minimal glTF reader and skinning, independent of worker.vision.body.gltf_template (tightly
    packed float / unsigned-int accessors only, which is what the sample files use)."""

    DTYPES = {5121: "<u1", 5123: "<u2", 5125: "<u4", 5126: "<f4"}
    SIZES = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT4": 16}

    def __init__(self, path: Path):
        self.gltf = pygltflib.GLTF2().load(str(path))
        blob = self.gltf.binary_blob()
        uri = self.gltf.buffers[0].uri
        self.data = bytes(blob) if uri is None else (path.parent / uri).read_bytes()

    def accessor(self, index: int) -> np.ndarray:
        acc = self.gltf.accessors[index]
        view = self.gltf.bufferViews[acc.bufferView]
        n = self.SIZES[acc.type]
        dtype = np.dtype(self.DTYPES[acc.componentType])
        assert view.byteStride in (None, n * dtype.itemsize), "reference reader: packed only"
        start = (view.byteOffset or 0) + (acc.byteOffset or 0)
        out = np.frombuffer(self.data, dtype, acc.count * n, start).reshape(acc.count, n)
        return out.astype(np.float64)

    @staticmethod
    def quaternion_matrix(q) -> np.ndarray:
        x, y, z, w = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
        return np.array(
            [
                [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
            ]
        )

    def local(self, node: pygltflib.Node, trs=None) -> np.ndarray:
        if node.matrix is not None and trs is None:
            return np.array(node.matrix, dtype=np.float64).reshape(4, 4).T
        t, r, s = trs if trs is not None else (node.translation, node.rotation, node.scale)
        M = np.eye(4)
        M[:3, :3] = self.quaternion_matrix(r if r is not None else [0, 0, 0, 1]) * np.asarray(
            s if s is not None else [1, 1, 1], dtype=np.float64
        )
        M[:3, 3] = t if t is not None else [0, 0, 0]
        return M

    def globals(self, locals_: dict[int, np.ndarray]) -> dict[int, np.ndarray]:
        out: dict[int, np.ndarray] = {}

        def visit(n: int, parent: np.ndarray) -> None:
            out[n] = parent @ locals_[n]
            for c in self.gltf.nodes[n].children or []:
                visit(c, out[n])

        for root in self.gltf.scenes[self.gltf.scene or 0].nodes:
            visit(root, np.eye(4))
        return out

    def as_loaded_locals(self) -> dict[int, np.ndarray]:
        return {i: self.local(n) for i, n in enumerate(self.gltf.nodes)}

    def skinned_mesh_nodes(self) -> list[int]:
        return [
            i for i, n in enumerate(self.gltf.nodes) if n.mesh is not None and n.skin is not None
        ]

    def bind_positions(self) -> np.ndarray:
        out = []
        for n in self.skinned_mesh_nodes():
            for prim in self.gltf.meshes[self.gltf.nodes[n].mesh].primitives:
                out.append(self.accessor(prim.attributes.POSITION))
        return np.concatenate(out)

    def skin(self, locals_: dict[int, np.ndarray]) -> np.ndarray:
        G = self.globals(locals_)
        out = []
        for n in self.skinned_mesh_nodes():
            sk = self.gltf.skins[self.gltf.nodes[n].skin]
            ibm = self.accessor(sk.inverseBindMatrices).reshape(-1, 4, 4).transpose(0, 2, 1)
            joint_matrix = np.array([G[j] for j in sk.joints]) @ ibm
            for prim in self.gltf.meshes[self.gltf.nodes[n].mesh].primitives:
                v = self.accessor(prim.attributes.POSITION)
                joints = self.accessor(prim.attributes.JOINTS_0).astype(int)
                w = self.accessor(prim.attributes.WEIGHTS_0)
                w = w / w.sum(axis=1, keepdims=True)
                M = np.einsum("vk,vkab->vab", w, joint_matrix[joints])
                out.append(np.einsum("vab,vb->va", M[:, :3, :3], v) + M[:, :3, 3])
        return np.concatenate(out)

    def slerp(self, a: np.ndarray, b: np.ndarray, s: float) -> np.ndarray:
        """glTF 2.0 Appendix C slerp (shortest path)."""
        d = float(np.dot(a, b))
        sign = 1.0 if d >= 0 else -1.0
        angle = np.arccos(min(abs(d), 1.0))
        if angle < 1e-12:
            return a
        return (np.sin(angle * (1 - s)) * a + sign * np.sin(angle * s) * b) / np.sin(angle)


@pytest.fixture(scope="module")
def loaded(testdata):
    """Per model: (Reference, GltfRig, BodyTemplate), loaded once for the module."""
    cache: dict[str, tuple] = {}

    def get(name: str):
        if name not in cache:
            path = testdata(MODELS[name])
            rig = load_rig(path)
            cache[name] = (Reference(path), rig, template_from_rig(rig, name))
        return cache[name]

    return get


# --------------------------------------------------------------------------- real models
@pytest.mark.parametrize("name", list(MODELS))
def test_as_loaded_template_is_gltf_skinning(loaded, name):
    ref, rig, template = loaded(name)
    expected = ref.skin(ref.as_loaded_locals())
    assert template.vertices.shape == expected.shape
    assert np.abs(template.vertices - expected).max() < VERTEX_TOL_M
    assert np.array_equal(rig.bind_vertices, ref.bind_positions())
    assert np.allclose(template.weights.sum(axis=1), 1.0, atol=EXACT_TOL)
    # Theta = 0 is the file as loaded, through the bind mesh and S_j = G_j^ref @ IBM_j.
    posed = template.pose(template.skeleton.zero_pose(), method="lbs")
    assert np.abs(posed - expected).max() < VERTEX_TOL_M
    assert template.skeleton.n_joints == len(rig.joint_nodes)
    assert template.skeleton.n_dof == 6 + 3 * (template.skeleton.n_joints - 1)


def _times(rig, animation) -> np.ndarray:
    start, end = rig.animation_range(animation)
    # Interior, off-keyframe times plus both ends.
    return np.concatenate(
        [[start], start + (end - start) * (np.arange(1, N_TIMES - 1) + 0.37) / (N_TIMES - 1), [end]]
    )


def _animated_locals(ref: Reference, rig, animation, time_s) -> dict[int, np.ndarray]:
    locals_ = rig.node_locals_at(animation, time_s)
    return {i: locals_[i] for i in range(len(locals_))}


@pytest.mark.parametrize("name", list(MODELS))
def test_animation_samples_match_keyframes(loaded, name):
    """Samplers return the raw keys at keyframe times and lerp / glTF slerp in between; node
    locals at a time are T * R * S of the sampled channels (reference quaternion code)."""
    ref, rig, _ = loaded(name)
    anim_index = rig.animations.index(ANIMATIONS.get(name, rig.animations)[0])
    anim = ref.gltf.animations[anim_index]
    slots = ("translation", "rotation", "scale")
    t_check = float(np.mean(rig.animation_range(anim_index))) + 0.013
    sampled: dict[int, list] = {}
    for ch in anim.channels:
        sampler = anim.samplers[ch.sampler]
        times = ref.accessor(sampler.input).ravel()
        keys = ref.accessor(sampler.output)
        rotation = ch.target.path == "rotation"
        for k in (0, len(times) // 2, len(times) - 1):
            got = sample_channel(times, keys, sampler.interpolation, float(times[k]), rotation)
            want = keys[k] / np.linalg.norm(keys[k]) if rotation else keys[k]
            assert min(np.abs(got - want).max(), np.abs(got + want).max()) < SAMPLER_TOL
        if len(times) > 1:
            s = 0.3
            t_mid = float((1 - s) * times[0] + s * times[1])
            got = sample_channel(times, keys, "LINEAR", t_mid, rotation)
            if rotation:
                a, b = (q / np.linalg.norm(q) for q in keys[:2])
                want = ref.slerp(a, b, s)
                assert min(np.abs(got - want).max(), np.abs(got + want).max()) < SLERP_TOL
            else:
                assert np.abs(got - ((1 - s) * keys[0] + s * keys[1])).max() < SAMPLER_TOL
        node = ref.gltf.nodes[ch.target.node]
        trs = sampled.setdefault(ch.target.node, [node.translation, node.rotation, node.scale])
        trs[slots.index(ch.target.path)] = sample_channel(
            times, keys, sampler.interpolation, t_check, rotation
        )
    L = rig.node_locals_at(anim_index, t_check)
    for n, trs in sampled.items():
        assert np.abs(L[n] - ref.local(ref.gltf.nodes[n], trs)).max() < SAMPLER_TOL


@pytest.mark.parametrize("name", list(MODELS))
def test_own_animation_reproduces_gltf_skinning(loaded, name):
    """The model's own animation, at several times, against glTF skinning of the same frame.

    * Posing with the rig transforms (pose_from_rig_globals): to VERTEX_TOL_M, every model.
    * Twists (rig_pose_to_theta, template.pose(theta, "lbs")): the rotations of the twist FK
      equal those of T_j = G_j(t) inv(G_j^ref) to TRANSFORM_TOL, and the vertex error is at
      most what twists cannot represent (pose_residual_m: translated non-root joints, see the
      measured values above) + VERTEX_TOL_M.
    """
    ref, rig, template = loaded(name)
    sk = template.skeleton
    for animation in ANIMATIONS.get(name, rig.animations[:1]):
        for t in _times(rig, animation):
            locals_ = _animated_locals(ref, rig, animation, t)
            expected = ref.skin(locals_)
            G_ref = ref.globals(locals_)
            G = rig.globals_at(animation, t)
            assert np.abs(G - np.array([G_ref[n] for n in rig.joint_nodes])).max() < EXACT_TOL
            direct = pose_from_rig_globals(template, G, method="lbs")
            assert np.abs(direct - expected).max() < VERTEX_TOL_M
            theta = rig_pose_to_theta(template, G)
            T = joint_transforms_from_rig(template, G)
            F = sk.forward_kinematics(theta)
            assert np.abs(F[:, :3, :3] - T[:, :3, :3]).max() < TRANSFORM_TOL
            error = np.abs(template.pose(theta, method="lbs") - expected).max()
            assert error < pose_residual_m(template, G, theta) + VERTEX_TOL_M


def _rotation_only_locals(ref: Reference, rig, animation: int, time_s: float) -> dict:
    """Node locals of ``animation`` at ``time_s`` with the translation and scale keys of every
    non-root joint left out (reference sampling of the channels, reference TRS code)."""
    anim = ref.gltf.animations[animation]
    root = rig.joint_nodes[int(np.flatnonzero(rig.parents < 0)[0])]
    joints = set(rig.joint_nodes)
    slots = ("translation", "rotation", "scale")
    trs = {i: [n.translation, n.rotation, n.scale] for i, n in enumerate(ref.gltf.nodes)}
    for ch in anim.channels:
        node, path = ch.target.node, ch.target.path
        if node in joints and node != root and path != "rotation":
            continue
        sampler = anim.samplers[ch.sampler]
        times = ref.accessor(sampler.input).ravel()
        keys = ref.accessor(sampler.output)
        trs[node][slots.index(path)] = sample_channel(
            times, keys, sampler.interpolation, time_s, path == "rotation"
        )
    return {i: ref.local(ref.gltf.nodes[i], trs[i]) for i in trs}


@pytest.mark.parametrize("name", list(MODELS))
def test_own_animation_rotations_reproduce_gltf_skinning(loaded, name):
    """The model's own animation with the non-root joint translations taken out (what twists
    can represent): twist posing reproduces glTF skinning of that frame to VERTEX_TOL_M."""
    ref, rig, template = loaded(name)
    for animation in ANIMATIONS.get(name, rig.animations[:1]):
        index = rig.animations.index(animation)
        for t in _times(rig, animation):
            locals_ = _rotation_only_locals(ref, rig, index, float(t))
            expected = ref.skin(locals_)
            G_all = ref.globals(locals_)
            G = np.array([G_all[n] for n in rig.joint_nodes])
            theta = rig_pose_to_theta(template, G)
            assert pose_residual_m(template, G, theta) < VERTEX_TOL_M
            assert np.abs(template.pose(theta, method="lbs") - expected).max() < VERTEX_TOL_M


@pytest.mark.parametrize("name", ["CesiumMan.glb", "RiggedFigure", "RiggedSimple"])
def test_unnamed_joints_get_stable_unique_names(loaded, testdata, name):
    ref, rig, template = loaded(name)
    assert all(ref.gltf.nodes[n].name is None for n in rig.joint_nodes)
    assert rig.joint_names == [f"joint{k}" for k in range(len(rig.joint_nodes))]
    assert len(set(template.skeleton.names)) == template.skeleton.n_joints
    again = load_template(testdata(MODELS[name]))
    assert again.skeleton.names == template.skeleton.names


def test_named_joints_keep_node_names(loaded):
    ref, rig, template = loaded("XBot")
    assert rig.joint_names == [ref.gltf.nodes[n].name for n in rig.joint_nodes]
    assert template.skeleton.n_joints == 67
    # Two meshes of one skin are merged.
    assert len(template.vertices) == sum(
        ref.accessor(p.attributes.POSITION).shape[0]
        for n in ref.skinned_mesh_nodes()
        for p in ref.gltf.meshes[ref.gltf.nodes[n].mesh].primitives
    )
    assert set(rig.animations) == {
        "agree",
        "headShake",
        "idle",
        "run",
        "sad_pose",
        "sneak_pose",
        "walk",
    }


def test_cesium_glb_and_gltf_give_identical_templates(loaded):
    """Same buffer bytes; the two JSON texts print some node floats with a different last digit
    (e.g. 0.9999998211860656 / ...657), hence EXACT_TOL rather than bit equality for the
    arrays computed from node transforms."""
    _, _, a = loaded("CesiumMan.glb")
    _, _, b = loaded("CesiumMan.gltf")
    assert a.skeleton.names == b.skeleton.names
    assert a.part_names == b.part_names
    assert a.skeleton.n_dof == b.skeleton.n_dof
    for attr in ("faces", "weights", "vertex_parts", "bind_vertices"):
        assert np.array_equal(getattr(a, attr), getattr(b, attr)), attr
    for attr in ("vertices", "bind_transforms"):
        assert np.abs(getattr(a, attr) - getattr(b, attr)).max() < EXACT_TOL, attr
    assert np.abs(a.skeleton.positions - b.skeleton.positions).max() < EXACT_TOL
    assert np.abs(a.skeleton.orientations - b.skeleton.orientations).max() < EXACT_TOL


# --------------------------------------------------------------------------- synthetic glTF
def _synthetic_document(
    tmp_path: Path, *, with_weights: bool = True, skin_order=(0, 1, 2)
) -> tuple[Path, dict]:
    """A .gltf with a data-URI buffer exercising what the sample files do not: two root joints
    (virtual root), a scaled and rotated non-joint ancestor, a mesh node with a transform (to be
    ignored), interleaved POSITION/NORMAL (byteStride 24), a sparse POSITION accessor,
    unsigned-byte JOINTS_0 and normalised unsigned-byte WEIGHTS_0, a triangle strip, STEP,
    CUBICSPLINE and LINEAR samplers. skin_order permutes the skin's joint list (nodes 1, 2, 3 =
    joint0, joint1, root). Returns the path and the arrays it encodes (in skin_order 0, 1, 2)."""
    rng = np.random.default_rng(7)
    V = 8
    positions = rng.normal(0.0, 0.5, (V, 3)).astype(np.float32)
    sparse_idx = np.array([1, 5], dtype=np.uint16)
    sparse_val = rng.normal(0.0, 0.5, (2, 3)).astype(np.float32)
    normals = np.tile(np.array([0, 0, 1], np.float32), (V, 1))
    joints = np.zeros((V, 4), np.uint8)
    joints[:, 0] = np.arange(V) % 3
    joints[:, 1] = (np.arange(V) + 1) % 3
    raw_w = np.zeros((V, 4), np.uint8)
    raw_w[:, 0] = 200
    raw_w[:, 1] = 55
    strip = np.arange(V, dtype=np.uint16)
    # Bind pose of the 3 joints (world frame of the skin), then their IBMs.
    bind_G = [rigid_transform(np.eye(3), p) for p in ([0, 0, 0], [0, 0, 1], [1, 0, 0])]
    ibm = np.array([np.linalg.inv(g) for g in bind_G], dtype=np.float32)
    order = list(skin_order)
    slot_of = np.argsort(order)  # joint k of the canonical order sits at slot_of[k]
    times = np.array([0.0, 1.0, 2.0], np.float32)
    cubic = np.zeros((9, 3), np.float32)  # (in-tangent, value, out-tangent) of p(t) = (t^3,0,0)
    for k, t in enumerate(times):
        cubic[3 * k] = cubic[3 * k + 2] = (3 * t * t, 0, 0)
        cubic[3 * k + 1] = (t**3, 0, 0)
    step_vals = np.array([[0, 0, 0], [0, 0.5, 0], [0, 1.0, 0]], np.float32)
    half = np.sqrt(0.5)
    rot_vals = np.array([[0, 0, 0, 1], [0, 0, half, half], [0, 0, 1, 0]], np.float32)

    chunks: list[bytes] = []
    views: list[dict] = []
    accessors: list[dict] = []

    def view(data: bytes, stride: int | None = None) -> int:
        offset = sum(len(c) for c in chunks)
        chunks.append(data + b"\0" * (-len(data) % 4))
        views.append({"buffer": 0, "byteOffset": offset, "byteLength": len(data)})
        if stride:
            views[-1]["byteStride"] = stride
        return len(views) - 1

    def accessor(**kw) -> int:
        accessors.append(kw)
        return len(accessors) - 1

    interleaved = np.concatenate([positions, normals], axis=1).tobytes()
    pn = view(interleaved, stride=24)
    pos = accessor(
        bufferView=pn,
        byteOffset=0,
        componentType=5126,
        count=V,
        type="VEC3",
        min=positions.min(0).tolist(),
        max=positions.max(0).tolist(),
        sparse={
            "count": 2,
            "indices": {"bufferView": view(sparse_idx.tobytes()), "componentType": 5123},
            "values": {"bufferView": view(sparse_val.tobytes())},
        },
    )
    nrm = accessor(bufferView=pn, byteOffset=12, componentType=5126, count=V, type="VEC3")
    attributes = {"POSITION": pos, "NORMAL": nrm}
    if with_weights:
        attributes["JOINTS_0"] = accessor(
            bufferView=view(slot_of[joints].astype(np.uint8).tobytes()),
            componentType=5121,
            count=V,
            type="VEC4",
        )
        attributes["WEIGHTS_0"] = accessor(
            bufferView=view(raw_w.tobytes()),
            componentType=5121,
            normalized=True,
            count=V,
            type="VEC4",
        )
    idx = accessor(bufferView=view(strip.tobytes()), componentType=5123, count=V, type="SCALAR")
    ibm_acc = accessor(
        bufferView=view(ibm[order].transpose(0, 2, 1).tobytes()),
        componentType=5126,
        count=3,
        type="MAT4",
    )
    t_acc = accessor(
        bufferView=view(times.tobytes()),
        componentType=5126,
        count=3,
        type="SCALAR",
        min=[0.0],
        max=[2.0],
    )
    cub_acc = accessor(bufferView=view(cubic.tobytes()), componentType=5126, count=9, type="VEC3")
    step_acc = accessor(
        bufferView=view(step_vals.tobytes()), componentType=5126, count=3, type="VEC3"
    )
    rot_acc = accessor(
        bufferView=view(rot_vals.tobytes()), componentType=5126, count=3, type="VEC4"
    )
    blob = b"".join(chunks)
    arm_q = [0.0, 0.0, np.sin(0.2), np.cos(0.2)]
    doc = {
        "asset": {"version": "2.0"},
        "scene": 0,
        "scenes": [{"nodes": [0, 4]}],
        "nodes": [
            {
                "name": "Armature",
                "children": [1, 3],
                "rotation": arm_q,
                "scale": [0.5] * 3,
                "translation": [0.1, 0.2, 0.3],
            },
            {"children": [2], "translation": [0, 0, 0.1]},  # joint 0, unnamed
            {"translation": [0, 0, 1.0], "rotation": [np.sin(0.1), 0, 0, np.cos(0.1)]},
            {"name": "root", "translation": [1.0, 0, 0]},  # a second root, named "root"
            {"mesh": 0, "skin": 0, "translation": [5.0, 5.0, 5.0]},  # ignored: skinned
        ],
        "meshes": [{"primitives": [{"attributes": attributes, "indices": idx, "mode": 5}]}],
        "skins": [{"joints": [[1, 2, 3][k] for k in order], "inverseBindMatrices": ibm_acc}],
        "animations": [
            {
                "name": "mixed",
                "samplers": [
                    {"input": t_acc, "output": cub_acc, "interpolation": "CUBICSPLINE"},
                    {"input": t_acc, "output": step_acc, "interpolation": "STEP"},
                    {"input": t_acc, "output": rot_acc, "interpolation": "LINEAR"},
                ],
                "channels": [
                    {"sampler": 0, "target": {"node": 1, "path": "translation"}},
                    {"sampler": 1, "target": {"node": 3, "path": "translation"}},
                    {"sampler": 2, "target": {"node": 2, "path": "rotation"}},
                ],
            },
            {
                "samplers": [{"input": t_acc, "output": rot_acc}],
                "channels": [{"sampler": 0, "target": {"node": 2, "path": "rotation"}}],
            },
        ],
        "accessors": accessors,
        "bufferViews": views,
        "buffers": [
            {
                "byteLength": len(blob),
                "uri": "data:application/gltf-buffer;base64," + base64.b64encode(blob).decode(),
            }
        ],
    }
    path = tmp_path / "synthetic.gltf"
    path.write_text(json.dumps(doc))
    full = positions.astype(np.float64)
    full[sparse_idx] = sparse_val
    w = np.zeros((V, 3))
    for k in range(2):
        np.add.at(w, (np.arange(V), joints[:, k]), raw_w[:, k] / 255.0)
    return path, {
        "positions": full,
        "weights": w,
        "ibm": ibm.astype(np.float64),
        "armature": doc["nodes"][0],
    }


def _trs(t=(0, 0, 0), q=(0, 0, 0, 1), s=(1, 1, 1)) -> np.ndarray:
    M = np.eye(4)
    M[:3, :3] = Reference.quaternion_matrix(q) * np.asarray(s, float)
    M[:3, 3] = t
    return M


def test_synthetic_accessors_hierarchy_and_virtual_root(tmp_path):
    path, enc = _synthetic_document(tmp_path)
    rig = load_rig(path)
    assert rig.joint_names == ["joint0", "joint1", "root"]
    assert list(rig.parents) == [-1, 0, -1]
    assert np.array_equal(rig.bind_vertices, enc["positions"])  # sparse applied, stride 24
    assert np.abs(rig.weights - enc["weights"] / enc["weights"].sum(1, keepdims=True)).max() < (
        EXACT_TOL
    )
    # Triangle strip (p_i, p_{i+1+i%2}, p_{i+2-i%2}).
    assert rig.faces[:2].tolist() == [[0, 1, 2], [1, 3, 2]]
    arm = enc["armature"]
    A = _trs(arm["translation"], arm["rotation"], arm["scale"])
    G = np.array(
        [
            A @ _trs((0, 0, 0.1)),
            A @ _trs((0, 0, 0.1)) @ _trs((0, 0, 1.0), (np.sin(0.1), 0, 0, np.cos(0.1))),
            A @ _trs((1.0, 0, 0)),
        ]
    )
    assert np.abs(rig.reference_globals() - G).max() < EXACT_TOL
    M = G @ enc["ibm"]
    expected = np.einsum("vj,jab,vb->va", rig.weights, M[:, :3, :3], enc["positions"]) + (
        rig.weights @ M[:, :3, 3]
    )
    template = template_from_rig(rig, "synthetic")
    assert np.abs(template.vertices - expected).max() < EXACT_TOL  # mesh node offset ignored
    sk = template.skeleton
    assert sk.names[0] == "root_1" and sk.joints[0].n_dof == 0  # virtual root, name kept free
    assert sk.n_dof == 6 + 3 * 3
    assert template.weights[:, 0].max() == 0.0
    # Scale 0.5 of the armature is removed from the joint frames, not from positions.
    assert np.allclose(sk.orientations @ np.swapaxes(sk.orientations, 1, 2), np.eye(3))
    # Joints: virtual root (at the first skin root), joint0, joint1, root.
    assert np.abs(sk.positions - G[[0, 0, 1, 2], :3, 3]).max() < EXACT_TOL


def test_skin_order_does_not_matter(tmp_path):
    """A skin listing a child before its parent loads with parents first; the template is the
    same up to the joint order (compared through the glTF node of each joint), and rig poses
    map through the permutation."""
    canonical = template_from_rig(load_rig(_synthetic_document(tmp_path)[0]), "a")
    permuted_dir = tmp_path / "permuted"
    permuted_dir.mkdir()
    rig = load_rig(_synthetic_document(permuted_dir, skin_order=(1, 2, 0))[0])
    assert rig.joint_nodes == [2, 3, 1]
    assert list(rig.parents) == [2, -1, -1]
    template = template_from_rig(rig, "b")
    sk = template.skeleton
    assert all(sk.parents[i] < i for i in range(1, sk.n_joints))
    nodes_a, nodes_b = canonical.metadata["gltf_nodes"], template.metadata["gltf_nodes"]
    assert sorted(nodes_a) == sorted(nodes_b)
    cols = [nodes_b.index(n) for n in nodes_a]
    assert np.abs(template.vertices - canonical.vertices).max() < EXACT_TOL
    assert np.abs(template.weights[:, cols] - canonical.weights).max() < EXACT_TOL
    assert np.abs(sk.positions[cols[1:]] - canonical.skeleton.positions[1:]).max() < EXACT_TOL
    G = rig.globals_at("animation1", 0.6)
    theta = rig_pose_to_theta(template, G)
    assert np.abs(template.pose(theta, "lbs") - rig.skin_lbs(G)).max() < VERTEX_TOL_M


def test_synthetic_samplers_step_cubic_linear(tmp_path):
    path, _ = _synthetic_document(tmp_path)
    rig = load_rig(path)
    assert rig.animations == ["mixed", "animation1"]
    for t in (0.0, 0.4, 1.0, 1.7, 2.0, 3.0):
        L = rig.node_locals_at("mixed", t)
        tc = min(t, 2.0)
        assert abs(L[1][0, 3] - tc**3) < SAMPLER_TOL  # Hermite reproduces the cubic exactly
        step = [0.0, 0.5, 1.0][min(int(np.floor(t)), 2)]
        assert abs(L[3][1, 3] - step) < SAMPLER_TOL
        angle = np.pi / 2 * tc  # slerp from 0 over 90 to 180 degrees about z
        assert abs(L[2][0, 0] - np.cos(angle)) < SAMPLER_TOL
        assert abs(L[2][1, 0] - np.sin(angle)) < SAMPLER_TOL


def test_synthetic_pose_through_virtual_root(tmp_path):
    """Through a virtual root, the first skin root moves with the root twist and the other
    roots rotate about their centres with it: such poses are reproduced exactly, whatever the
    (uniform) scale of the non-joint ancestor."""
    path, _ = _synthetic_document(tmp_path)
    rig = load_rig(path)
    template = template_from_rig(rig, "synthetic")
    G_ref = rig.reference_globals()
    rng = np.random.default_rng(3)
    for _ in range(3):
        locals_ = rig.node_local.copy()
        for j in (0, 1):
            locals_[j, :3, :3] = Reference.quaternion_matrix(rng.normal(size=4))
        locals_[0, :3, 3] += rng.normal(0, 0.2, 3)
        G = rig.joint_globals(locals_)
        T_first = G[0] @ np.linalg.inv(G_ref[0])
        spin = _trs(q=rng.normal(size=4))
        G[2] = T_first @ G_ref[2] @ spin
        theta = rig_pose_to_theta(template, G)
        assert pose_residual_m(template, G, theta) < VERTEX_TOL_M
        assert np.abs(template.pose(theta, "lbs") - rig.skin_lbs(G)).max() < VERTEX_TOL_M


def test_missing_weights_use_bone_heat(tmp_path):
    path, enc = _synthetic_document(tmp_path, with_weights=False)
    rig = load_rig(path)
    assert rig.weights_source == "bone_heat"
    assert rig.weights.shape == (len(enc["positions"]), 3)
    assert np.allclose(rig.weights.sum(axis=1), 1.0, atol=EXACT_TOL)
    assert np.all(rig.weights >= 0.0)
    template = template_from_rig(rig, "heat")
    assert template.metadata["weights_source"] == "bone_heat"


def test_bad_inputs_raise(tmp_path, loaded):
    bad = tmp_path / "bad.glb"
    bad.write_bytes(b"not a gltf at all")
    with pytest.raises(GltfTemplateError):
        load_rig(bad)
    with pytest.raises(GltfTemplateError, match="no such file"):
        load_rig(tmp_path / "missing.glb")
    _, rig, template = loaded("RiggedSimple")
    with pytest.raises(GltfTemplateError, match=r"expected \(2, 4, 4\)"):
        rig_pose_to_theta(template, np.zeros((3, 4, 4)))
    with pytest.raises(GltfTemplateError, match="not in"):
        rig.node_locals_at("no such animation", 0.0)
    with pytest.raises(GltfTemplateError, match="dof_per_joint"):
        template_from_rig(rig, "x", dof_per_joint=4)


# --------------------------------------------------------------------------- theta decomposition
def test_angles_for_axes_recover_rotations():
    rng = np.random.default_rng(11)
    from scipy.spatial.transform import Rotation

    for axes in (np.eye(3), np.eye(3)[[2, 0, 1]], np.eye(3)[[1, 0, 2]]):
        for _ in range(20):
            R = Rotation.random(random_state=rng).as_matrix()
            a = angles_for_axes(R, axes)
            got = np.eye(3)
            for angle, ax in zip(a, axes, strict=True):
                got = got @ Rotation.from_rotvec(angle * ax).as_matrix()
            assert np.abs(got - R).max() < EXACT_TOL
    # Gimbal lock (second angle +-90 deg) still composes to R, without a warning.
    R = Rotation.from_euler("XYZ", [0.3, np.pi / 2, -0.2]).as_matrix()
    a = angles_for_axes(R, np.eye(3))
    assert np.abs(Rotation.from_euler("XYZ", a).as_matrix() - R).max() < EXACT_TOL
    # One axis: the angle of a rotation about that axis.
    axis = np.array([[0.0, 0.6, 0.8]])
    R = Rotation.from_rotvec(0.7 * axis[0]).as_matrix()
    assert abs(angles_for_axes(R, axis)[0] - 0.7) < EXACT_TOL


# --------------------------------------------------------------------------- writer
def _box_template(colors: bool = True) -> BodyTemplate:
    """Human skeleton (1-, 2- and 3-DoF joints with limits) with a box per bone and up to 6
    influences per vertex (the writer keeps 4)."""
    sk = human_skeleton(1.7)
    seg = sk.bone_segments()
    verts, faces, owner = [], [], []
    for j in range(sk.n_joints):
        a, b = seg[j]
        box = trimesh.creation.box(extents=[0.06, 0.06, max(np.linalg.norm(b - a), 0.05)])
        T = np.eye(4)
        if np.linalg.norm(b - a) > 1e-9:
            T = trimesh.geometry.align_vectors([0, 0, 1], (b - a) / np.linalg.norm(b - a))
        T[:3, 3] = (a + b) / 2
        box.apply_transform(T)
        faces.append(box.faces + sum(len(v) for v in verts))
        verts.append(box.vertices)
        owner += [j] * len(box.vertices)
    V, F, owner = np.concatenate(verts), np.concatenate(faces), np.array(owner)
    rng = np.random.default_rng(0)
    W = np.zeros((len(V), sk.n_joints))
    W[np.arange(len(V)), owner] = 1.0
    W += rng.random(W.shape) * (rng.random(W.shape) < 0.2) * 0.3
    W /= W.sum(axis=1, keepdims=True)
    parts = part_of_joint_indices(sk)[owner]
    return BodyTemplate(
        "boxes", sk, V, F, W, BODY_PARTS, parts, colors=rng.random((len(V), 3)) if colors else None
    )


def _top4_dense(weights: np.ndarray) -> np.ndarray:
    j, w = top_weights(weights)
    out = np.zeros_like(weights)
    np.add.at(out, (np.repeat(np.arange(len(weights)), j.shape[1]), j.ravel()), w.ravel())
    return out


def _assert_same_template(a: BodyTemplate, b: BodyTemplate) -> None:
    assert b.skeleton.names == a.skeleton.names
    assert np.array_equal(b.skeleton.parents, a.skeleton.parents)
    assert np.abs(b.skeleton.positions - a.skeleton.positions).max() < ROUND_TRIP_TOL
    assert np.abs(b.skeleton.orientations - a.skeleton.orientations).max() < ROUND_TRIP_TOL
    assert b.skeleton.n_dof == a.skeleton.n_dof
    assert np.abs(b.skeleton.dof_axes - a.skeleton.dof_axes).max() < ROUND_TRIP_TOL
    assert np.array_equal(b.skeleton.lower_limits, a.skeleton.lower_limits)
    assert np.array_equal(b.skeleton.upper_limits, a.skeleton.upper_limits)
    assert b.part_names == a.part_names
    assert np.array_equal(b.vertex_parts, a.vertex_parts)
    assert np.array_equal(b.faces, a.faces)
    assert np.abs(b.vertices - a.vertices).max() < ROUND_TRIP_TOL
    assert np.abs(b.weights - _top4_dense(a.weights)).max() < ROUND_TRIP_TOL


def test_writer_round_trip_human_skeleton(tmp_path):
    template = _box_template()
    path = write_template_glb(template, tmp_path / "boxes.glb")
    back = load_template(path)
    _assert_same_template(template, back)
    assert np.abs(back.colors - template.colors).max() < ROUND_TRIP_TOL
    for a, b in zip(template.skeleton.joints, back.skeleton.joints, strict=True):
        assert (a.tip is None) == (b.tip is None)
        if a.tip is not None:
            assert np.abs(a.tip - b.tip).max() < ROUND_TRIP_TOL
    # The same pose moves both alike (weights cut to 4 influences on the original's side).
    top4 = BodyTemplate(
        "top4",
        template.skeleton,
        template.vertices,
        template.faces,
        _top4_dense(template.weights),
        template.part_names,
        template.vertex_parts,
    )
    theta = np.random.default_rng(5).normal(0.0, 0.3, template.skeleton.n_dof)
    for method in ("lbs", "dqs"):
        assert np.abs(back.pose(theta, method) - top4.pose(theta, method)).max() < ROUND_TRIP_TOL
    # A rig pose of the written file maps back to the same transforms (1- and 2-DoF joints).
    rig = load_rig(path)
    G = template.skeleton.forward_kinematics(theta) @ rigid_transform(
        template.skeleton.orientations, template.skeleton.positions
    )
    recovered = rig_pose_to_theta(back, G)
    F = back.skeleton.forward_kinematics(recovered)
    assert np.abs(F - template.skeleton.forward_kinematics(theta)).max() < TRANSFORM_TOL
    assert rig.joint_names == template.skeleton.names


def test_writer_round_trip_real_model(tmp_path, loaded):
    _, _, template = loaded("CesiumMan.glb")
    path = write_template_glb(template, tmp_path / "cesium.glb", color=(0.8, 0.2, 0.1))
    back = load_template(path)
    _assert_same_template(template, back)
    assert back.colors is None
    assert back.metadata["base_color"] == (0.8, 0.2, 0.1, 1.0)


@pytest.fixture(scope="module")
def human():
    """The parametric human template (worker.vision.body.human_template), built once."""
    module = pytest.importorskip("worker.vision.body.human_template")
    return module.human_template(name="p1", colors={"head": (0.9, 0.7, 0.6)})


def test_writer_round_trip_parametric_human(tmp_path, human):
    back = load_template(write_template_glb(human, tmp_path / "p1.glb"), "p1")
    _assert_same_template(human, back)
    assert np.abs(back.colors - human.colors).max() < ROUND_TRIP_TOL
    theta = np.random.default_rng(9).normal(0.0, 0.2, human.skeleton.n_dof)
    assert np.abs(back.pose(theta) - human.pose(theta)).max() < ROUND_TRIP_TOL


def test_writer_is_deterministic_and_checks_colour(tmp_path):
    template = _box_template()
    first = template_glb_bytes(template)
    assert template_glb_bytes(_box_template()) == first
    assert write_template_glb(template, tmp_path / "a.glb").read_bytes() == first
    with pytest.raises(GltfWriteError, match="color"):
        template_glb_bytes(template, color=(2.0, 0.0, 0.0))


VIEWER_NODE_MODULES = Path(__file__).resolve().parents[1] / "client" / "viewer" / "node_modules"


def _node_env() -> dict[str, str]:
    """Environment in which node resolves the viewer's npm packages (make setup installs them)."""
    import os

    env = dict(os.environ)
    env["NODE_PATH"] = os.pathsep.join(
        p for p in (str(VIEWER_NODE_MODULES), env.get("NODE_PATH")) if p
    )
    return env


def _validator_available() -> str | None:
    """Why the Khronos glTF validator cannot run here, or None if it can (node with the npm
    package gltf-validator resolvable, e.g. via NODE_PATH or the repo's node_modules)."""
    if shutil.which("node") is None:
        return "node is not installed"
    probe = subprocess.run(
        ["node", "-e", "require.resolve('gltf-validator')"],
        capture_output=True,
        cwd=Path(__file__).resolve().parents[1],
        env=_node_env(),
    )
    if probe.returncode != 0:
        return "npm package gltf-validator is not installed (offline: nothing to run)"
    return None


def test_written_glb_passes_khronos_validator(tmp_path, loaded, request):
    import os

    reason = _validator_available()
    if reason is not None:
        if os.environ.get("TROUPE_REQUIRE_VALIDATOR") == "1":
            pytest.fail(f"Khronos glTF validator required but unavailable: {reason}")
        pytest.skip(f"Khronos glTF validator unavailable: {reason}")
    human = request.getfixturevalue("human")
    _, _, cesium = loaded("CesiumMan.glb")
    files = [
        write_template_glb(_box_template(), tmp_path / "boxes.glb"),
        write_template_glb(cesium, tmp_path / "cesium.glb", color=(0.5, 0.5, 0.5)),
        write_template_glb(human, tmp_path / "human.glb"),
    ]
    script = (
        "const v=require('gltf-validator');const fs=require('fs');"
        "v.validateBytes(new Uint8Array(fs.readFileSync(process.argv[1])))"
        ".then(r=>{console.log(JSON.stringify(r.issues));});"
    )
    for f in files:
        out = subprocess.run(
            ["node", "-e", script, str(f)],
            capture_output=True,
            text=True,
            cwd=Path(__file__).resolve().parents[1],
            check=True,
            env=_node_env(),
        )
        issues = json.loads(out.stdout)
        assert issues["numErrors"] == 0 and issues["numWarnings"] == 0, issues["messages"][:5]
