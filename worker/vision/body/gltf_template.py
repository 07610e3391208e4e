"""Rigged glTF 2.0 skins as body templates (paper Sec. 4, body model; bundle ``templates/*.glb``).

glTF semantics used here (glTF 2.0 specification, "Skins" and "Animations"):

* Node local transforms are ``T * R * S`` (translation, unit quaternion ``(x, y, z, w)``, scale)
  or a column-major ``matrix``; a node's global transform G is the product of the locals from the
  scene root down to it.
* A skinned vertex is ``v' = sum_j w_j (G_j @ IBM_j) v`` with ``v`` the POSITION in the skin's
  space (the bind pose), G_j the global transform of joint j and IBM_j its inverse bind matrix.
  The transform of the node holding a skinned mesh is ignored.
* The node transforms *as loaded* are the person's first-frame pose, which becomes the template's
  reference pose (Theta = 0). The bind pose is whatever the inverse bind matrices say.

Mapping to our skeleton (``worker.vision.body.skeleton``): every skin joint becomes one Joint at the
translation of G_j^ref, with the joint frame O_j = the rotation of G_j^ref with any scale
removed (polar decomposition). A pose of the rig with globals G_j(t) moves the points of bone j
by T_j = G_j(t) @ inv(G_j^ref); :func:`rig_pose_to_theta` writes the root's T as the root twist
and every other joint's rotation relative to its parent in the joint's axes. Translations of
non-root joints (and non-uniform scale) are not representable by twists; their size is given by
:func:`pose_residual_m`, and :func:`pose_from_rig_globals` poses with the rig transforms
directly.

Vertex order of a loaded template: skinned mesh nodes of the active scene by node index, each
mesh's primitives in order (a primitive whose attributes were already read, e.g. a mesh used by
two nodes, is not duplicated).
"""

from __future__ import annotations

import base64
import heapq
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from urllib.parse import unquote

import numpy as np
import pygltflib
from scipy.linalg import polar
from scipy.spatial.transform import Rotation, Slerp

from worker.vision.body.human_skeleton import BODY_PARTS, PART_OF_JOINT
from worker.vision.body.skeleton import ROOT_DOF, Joint, Skeleton
from worker.vision.body.skinning import SkinningMethod, linear_blend_skinning, skin
from worker.vision.body.template import BodyTemplate
from worker.vision.body.twists import exp_twist, log_twist, rigid_transform

#: Rotational DoF of every non-root joint of a loaded rig (identity x, y, z axes).
DEFAULT_DOF_PER_JOINT = 3
#: Name of the joint added when the skin joints have several roots.
VIRTUAL_ROOT_NAME = "root"
#: Key of our own data in glTF ``extras`` (written by worker.vision.body.gltf_writer).
EXTRAS_KEY = "troupe"
#: Custom vertex attribute with the body-part id of each vertex (glTF: leading underscore).
PART_ATTRIBUTE = "_PART"
#: Axes closer to orthonormal than this (dot products, unit-less) use the Euler decomposition.
ORTHONORMAL_TOL = 1e-9
#: A weight row summing to less than this has no influence and is given to the root joint.
MIN_WEIGHT_SUM = 1e-12

_COMPONENT_DTYPES: dict[int, np.dtype] = {
    5120: np.dtype("<i1"),
    5121: np.dtype("<u1"),
    5122: np.dtype("<i2"),
    5123: np.dtype("<u2"),
    5125: np.dtype("<u4"),
    5126: np.dtype("<f4"),
}
# Largest value of a normalised integer component (glTF 2.0 "Animations", normalisation table).
_NORMALISED_MAX = {5120: 127.0, 5121: 255.0, 5122: 32767.0, 5123: 65535.0}
_TYPE_SHAPES = {
    "SCALAR": (1,),
    "VEC2": (2,),
    "VEC3": (3,),
    "VEC4": (4,),
    "MAT2": (2, 2),
    "MAT3": (3, 3),
    "MAT4": (4, 4),
}
_TRIANGLES, _TRIANGLE_STRIP, _TRIANGLE_FAN = 4, 5, 6
_PATHS = ("translation", "rotation", "scale")


class GltfTemplateError(ValueError):
    """A glTF file cannot be read as a rigged template, or a pose does not fit the template."""


# --------------------------------------------------------------------------- buffers, accessors
def _align4(n: int) -> int:
    return (n + 3) // 4 * 4


class _GltfData:
    """A pygltflib document with its buffers resolved (GLB blob, data URI or external file)."""

    def __init__(self, gltf: pygltflib.GLTF2, base_dir: Path):
        self.gltf = gltf
        self.buffers = [self._buffer(i, b, base_dir) for i, b in enumerate(gltf.buffers)]

    def _buffer(self, index: int, buf: pygltflib.Buffer, base_dir: Path) -> bytes:
        if buf.uri is None:
            blob = self.gltf.binary_blob()
            if blob is None:
                raise GltfTemplateError(f"buffer {index} has no uri and the file has no GLB blob")
            return bytes(blob)
        if buf.uri.startswith("data:"):
            # pygltflib decodes only one MIME type; glTF also allows application/gltf-buffer.
            head, _, payload = buf.uri.partition(",")
            if not head.endswith(";base64"):
                raise GltfTemplateError(f"buffer {index}: only base64 data URIs are supported")
            return base64.b64decode(payload)
        path = base_dir / unquote(buf.uri)
        if not path.is_file():
            raise GltfTemplateError(f"buffer {index}: file {path} not found")
        return path.read_bytes()

    def _view_bytes(
        self, view_index: int, offset: int, count: int, element: int, stride: int | None
    ) -> np.ndarray:
        """(count, element) uint8: the bytes of ``count`` elements of a buffer view."""
        view = self.gltf.bufferViews[view_index]
        data = self.buffers[view.buffer]
        start = (view.byteOffset or 0) + offset
        stride = stride or element
        end = start + (count - 1) * stride + element if count else start
        if end > (view.byteOffset or 0) + view.byteLength or end > len(data):
            raise GltfTemplateError(f"bufferView {view_index}: accessor reads past its end")
        raw = np.frombuffer(data, dtype=np.uint8)
        return np.lib.stride_tricks.as_strided(
            raw[start:], shape=(count, element), strides=(stride, 1), writeable=False
        ).copy()

    def accessor(self, index: int) -> np.ndarray:
        """Values of accessor ``index``: (count, n) for SCALAR/VECn, (count, r, c) for MATn in
        row-major (mathematical) order. float64 for float or normalised components, int64 for
        plain integers. Handles byteStride, matrix column padding, normalisation and sparse."""
        acc = self.gltf.accessors[index]
        if acc.componentType not in _COMPONENT_DTYPES or acc.type not in _TYPE_SHAPES:
            raise GltfTemplateError(
                f"accessor {index}: unsupported componentType {acc.componentType} / type {acc.type}"
            )
        dtype = _COMPONENT_DTYPES[acc.componentType]
        shape = _TYPE_SHAPES[acc.type]
        rows, cols = (shape[0], 1) if len(shape) == 1 else shape
        # Matrix columns start on 4-byte boundaries (glTF 2.0 "Data alignment").
        column = rows * dtype.itemsize if len(shape) == 1 else _align4(rows * dtype.itemsize)
        element = column * cols
        if acc.bufferView is None:
            values = np.zeros((acc.count, rows * cols), dtype=dtype)
        else:
            stride = self.gltf.bufferViews[acc.bufferView].byteStride
            raw = self._view_bytes(acc.bufferView, acc.byteOffset or 0, acc.count, element, stride)
            used = np.concatenate(
                [np.arange(c * column, c * column + rows * dtype.itemsize) for c in range(cols)]
            )
            values = np.ascontiguousarray(raw[:, used]).view(dtype).reshape(acc.count, rows * cols)
        if acc.sparse is not None and acc.sparse.count:
            values = values.copy()
            sp = acc.sparse
            idx_dtype = _COMPONENT_DTYPES[sp.indices.componentType]
            idx_raw = self._view_bytes(
                sp.indices.bufferView,
                sp.indices.byteOffset or 0,
                sp.count,
                idx_dtype.itemsize,
                None,
            )
            idx = idx_raw.view(idx_dtype).ravel().astype(np.int64)
            val_raw = self._view_bytes(
                sp.values.bufferView, sp.values.byteOffset or 0, sp.count, element, None
            )
            used = np.concatenate(
                [np.arange(c * column, c * column + rows * dtype.itemsize) for c in range(cols)]
            )
            val = np.ascontiguousarray(val_raw[:, used]).view(dtype).reshape(sp.count, -1)
            if idx.size and (idx.min() < 0 or idx.max() >= acc.count):
                raise GltfTemplateError(f"accessor {index}: sparse index out of range")
            values[idx] = val
        if dtype.kind == "f":
            out = values.astype(np.float64)
        elif acc.normalized:
            out = np.maximum(values.astype(np.float64) / _NORMALISED_MAX[acc.componentType], -1.0)
        else:
            out = values.astype(np.int64)
        if len(shape) == 2:  # stored column-major
            return np.swapaxes(out.reshape(acc.count, cols, rows), 1, 2)
        return out


# --------------------------------------------------------------------------- node transforms
def trs_matrix(translation: np.ndarray, rotation: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """4x4 local transform T * R * S of glTF nodes.

    translation: (..., 3) metres; rotation: (..., 4) quaternion (x, y, z, w), normalised here;
    scale: (..., 3). Returns (..., 4, 4) float64.
    """
    translation = np.asarray(translation, dtype=np.float64)
    rotation = np.asarray(rotation, dtype=np.float64)
    scale = np.asarray(scale, dtype=np.float64)
    lead = np.broadcast_shapes(translation.shape[:-1], rotation.shape[:-1], scale.shape[:-1])
    R = Rotation.from_quat(np.broadcast_to(rotation, lead + (4,)).reshape(-1, 4)).as_matrix()
    out = rigid_transform(R.reshape(lead + (3, 3)), np.broadcast_to(translation, lead + (3,)))
    out[..., :3, :3] *= np.broadcast_to(scale, lead + (3,))[..., None, :]
    return out


def _node_trs(node: pygltflib.Node) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
    t = np.array(node.translation if node.translation is not None else [0.0, 0.0, 0.0], float)
    r = np.array(node.rotation if node.rotation is not None else [0.0, 0.0, 0.0, 1.0], float)
    s = np.array(node.scale if node.scale is not None else [1.0, 1.0, 1.0], float)
    matrix = None
    if node.matrix is not None:
        matrix = np.array(node.matrix, dtype=np.float64).reshape(4, 4).T  # column-major
    return t, r, s, matrix


def _node_parents(gltf: pygltflib.GLTF2) -> np.ndarray:
    parents = np.full(len(gltf.nodes), -1, dtype=np.int64)
    for i, node in enumerate(gltf.nodes):
        for c in node.children or []:
            if parents[c] != -1:
                raise GltfTemplateError(f"node {c} has two parents ({parents[c]} and {i})")
            parents[c] = i
    return parents


def _topological_nodes(parents: np.ndarray) -> np.ndarray:
    """Node indices ordered so that every parent comes before its children."""
    depth = np.full(len(parents), -1, dtype=np.int64)
    for i in range(len(parents)):
        chain = [i]
        while depth[chain[-1]] < 0 and parents[chain[-1]] >= 0:
            chain.append(int(parents[chain[-1]]))
            if len(chain) > len(parents) + 1:
                raise GltfTemplateError(f"the node hierarchy has a cycle through node {i}")
        base = depth[chain[-1]] if depth[chain[-1]] >= 0 else 0
        for k, n in enumerate(reversed(chain)):
            if depth[n] < 0:
                depth[n] = base + k
    return np.argsort(depth, kind="stable")


def world_transforms(locals_: np.ndarray, parents: np.ndarray, order: np.ndarray) -> np.ndarray:
    """Global transforms G_n = G_parent(n) @ L_n of all nodes.

    locals_: (n_nodes, 4, 4) float64; parents: (n_nodes,) int, -1 for roots; order: parents
    before children. Returns (n_nodes, 4, 4).
    """
    out = np.empty_like(locals_)
    for n in order:
        p = parents[n]
        out[n] = locals_[n] if p < 0 else out[p] @ locals_[n]
    return out


# --------------------------------------------------------------------------- animation sampling
@dataclass(frozen=True)
class _Channel:
    node: int
    path: str  # "translation" | "rotation" | "scale"
    times: np.ndarray  # (K,) seconds, increasing
    values: np.ndarray  # (K, n), or (3K, n) for CUBICSPLINE (in-tangent, value, out-tangent)
    interpolation: str  # "LINEAR" | "STEP" | "CUBICSPLINE"


def sample_channel(
    times: np.ndarray, values: np.ndarray, interpolation: str, time_s: float, rotation: bool
) -> np.ndarray:
    """Value of one glTF animation sampler at ``time_s`` (glTF 2.0 Appendix C, interpolation).

    times: (K,) seconds; values: (K, n), for CUBICSPLINE (3K, n) as (a_k, v_k, b_k) triplets.
    Outside [times[0], times[-1]] the first / last value is held. LINEAR is a lerp, or a
    shortest-path slerp for rotations (scipy Slerp); STEP holds v_k; CUBICSPLINE is the cubic
    Hermite spline with tangents scaled by the key interval. Returns (n,) float64 (rotations
    normalised, x y z w).
    """
    times = np.asarray(times, dtype=np.float64)
    values = np.asarray(values, dtype=np.float64)
    cubic = interpolation == "CUBICSPLINE"
    keys = values[1::3] if cubic else values
    if len(keys) != len(times):
        raise GltfTemplateError(f"sampler has {len(times)} times and {len(keys)} values")

    def done(v: np.ndarray) -> np.ndarray:
        return v / np.linalg.norm(v) if rotation else v

    if len(times) == 1 or time_s <= times[0]:
        return done(keys[0].copy())
    if time_s >= times[-1]:
        return done(keys[-1].copy())
    k = int(np.searchsorted(times, time_s, side="right")) - 1
    if interpolation == "STEP":
        return done(keys[k].copy())
    dt = times[k + 1] - times[k]
    s = (time_s - times[k]) / dt
    if interpolation == "LINEAR":
        if rotation:
            pair = Rotation.from_quat(keys[k : k + 2])
            return Slerp([0.0, 1.0], pair)([s]).as_quat()[0]
        return (1.0 - s) * keys[k] + s * keys[k + 1]
    if cubic:
        out_tangent, in_tangent = values[3 * k + 2], values[3 * (k + 1)]
        s2, s3 = s * s, s * s * s
        v = (
            (2 * s3 - 3 * s2 + 1) * keys[k]
            + (s3 - 2 * s2 + s) * dt * out_tangent
            + (-2 * s3 + 3 * s2) * keys[k + 1]
            + (s3 - s2) * dt * in_tangent
        )
        return done(v)
    raise GltfTemplateError(f"unknown interpolation {interpolation!r}")


# --------------------------------------------------------------------------- the rig
@dataclass
class GltfRig:
    """Raw rig data of one glTF skin, in glTF semantics (see the module docstring).

    joint_names: stable unique names, one per skin joint (node name, else ``joint{k}``).
    joint_nodes: node index of each skin joint.
    parents: (J,) int64, index of the nearest ancestor that is a joint of the skin, -1 for roots.
    node_local: (J, 4, 4) float64, local transforms of the joint nodes as loaded.
    inverse_bind: (J, 4, 4) float64 inverse bind matrices IBM_j.
    bind_vertices: (V, 3) float64 POSITION in the skin's space (bind pose), units of the file.
    faces: (F, 3) int64 triangles.
    weights: (V, J) float64 dense skinning weights, rows normalised to sum 1.
    animations: names of the animations (``animation{i}`` where unnamed).
    node_parents: (n_nodes,) int64 parent of every node, -1 at the top.
    node_locals: (n_nodes, 4, 4) float64 local transforms of all nodes as loaded.
    colors: (V, 3) float64 in [0, 1] from COLOR_0, or None.
    vertex_parts, part_names: per-vertex part ids (custom attribute ``_PART``) and the names
        (mesh extras) as written by worker.vision.body.gltf_writer, or None.
    joint_extras: per joint, the node's ``extras[EXTRAS_KEY]`` dict (empty if none).
    weights_source: "file" or "bone_heat".
    """

    joint_names: list[str]
    joint_nodes: list[int]
    parents: np.ndarray
    node_local: np.ndarray
    inverse_bind: np.ndarray
    bind_vertices: np.ndarray
    faces: np.ndarray
    weights: np.ndarray
    animations: list[str]
    node_parents: np.ndarray
    node_locals: np.ndarray
    colors: np.ndarray | None = None
    vertex_parts: np.ndarray | None = None
    part_names: tuple[str, ...] | None = None
    joint_extras: list[dict] = field(default_factory=list)
    weights_source: str = "file"
    base_color: tuple[float, ...] | None = None
    source: str = ""
    _node_trs: tuple = field(default=(), repr=False)
    _channels: dict = field(default_factory=dict, repr=False)
    _order: np.ndarray | None = field(default=None, repr=False)

    @property
    def n_joints(self) -> int:
        return len(self.joint_nodes)

    def _node_order(self) -> np.ndarray:
        if self._order is None:
            self._order = _topological_nodes(self.node_parents)
        return self._order

    def _animation_key(self, animation: str | int) -> str:
        if isinstance(animation, int | np.integer):
            if not 0 <= animation < len(self.animations):
                raise GltfTemplateError(f"animation {animation}: the file has {self.animations}")
            return self.animations[int(animation)]
        if animation not in self._channels:
            raise GltfTemplateError(f"animation {animation!r} not in {self.animations}")
        return animation

    def animation_range(self, animation: str | int) -> tuple[float, float]:
        """(start, end) seconds covered by the keyframes of ``animation``."""
        chans = self._channels[self._animation_key(animation)]
        if not chans:
            return 0.0, 0.0
        return min(float(c.times[0]) for c in chans), max(float(c.times[-1]) for c in chans)

    def node_locals_at(self, animation: str | int, time_s: float) -> np.ndarray:
        """Local transforms of all nodes at ``time_s`` seconds of ``animation`` (name or index):
        (n_nodes, 4, 4) float64, unanimated properties as loaded."""
        chans = self._channels[self._animation_key(animation)]
        t, r, s, matrices = self._node_trs
        t, r, s = t.copy(), r.copy(), s.copy()
        animated = np.zeros(len(t), dtype=bool)
        for c in chans:
            if matrices[c.node] is not None:
                raise GltfTemplateError(f"animation targets node {c.node}, which has a matrix")
            value = sample_channel(c.times, c.values, c.interpolation, time_s, c.path == "rotation")
            {"translation": t, "rotation": r, "scale": s}[c.path][c.node] = value
            animated[c.node] = True
        out = self.node_locals.copy()
        out[animated] = trs_matrix(t[animated], r[animated], s[animated])
        return out

    def joint_locals_at(self, animation: str | int, time_s: float) -> np.ndarray:
        """Local transforms of the skin joints at ``time_s``: (J, 4, 4) float64."""
        return self.node_locals_at(animation, time_s)[self.joint_nodes]

    def joint_globals(
        self, joint_locals: np.ndarray, *, node_locals: np.ndarray | None = None
    ) -> np.ndarray:
        """Global transforms G_j of the joints (J, 4, 4) from their locals (J, 4, 4), including
        the transforms of non-joint ancestors, taken from ``node_locals`` (n_nodes, 4, 4) or,
        by default, as loaded."""
        joint_locals = np.asarray(joint_locals, dtype=np.float64)
        if joint_locals.shape != (self.n_joints, 4, 4):
            raise GltfTemplateError(
                f"joint_locals: expected ({self.n_joints}, 4, 4), got {joint_locals.shape}"
            )
        base = self.node_locals if node_locals is None else np.asarray(node_locals, np.float64)
        if base.shape != self.node_locals.shape:
            raise GltfTemplateError(
                f"node_locals: expected {self.node_locals.shape}, got {base.shape}"
            )
        locals_ = base.copy()
        locals_[self.joint_nodes] = joint_locals
        return world_transforms(locals_, self.node_parents, self._node_order())[self.joint_nodes]

    def globals_at(self, animation: str | int, time_s: float) -> np.ndarray:
        """Joint globals G_j(t) (J, 4, 4) at ``time_s`` of ``animation``, with animated
        non-joint ancestors taken into account."""
        locals_ = self.node_locals_at(animation, time_s)
        return world_transforms(locals_, self.node_parents, self._node_order())[self.joint_nodes]

    def reference_globals(self) -> np.ndarray:
        """Joint globals G_j^ref of the file as loaded: (J, 4, 4)."""
        return self.joint_globals(self.node_local)

    def skin_lbs(self, joint_globals: np.ndarray) -> np.ndarray:
        """glTF skinning: v' = sum_j w_j (G_j @ IBM_j) v of the bind vertices. (V, 3) float64."""
        joint_globals = np.asarray(joint_globals, dtype=np.float64)
        if joint_globals.shape != (self.n_joints, 4, 4):
            raise GltfTemplateError(
                f"joint_globals: expected ({self.n_joints}, 4, 4), got {joint_globals.shape}"
            )
        return linear_blend_skinning(
            self.bind_vertices, self.weights, joint_globals @ self.inverse_bind
        )


# --------------------------------------------------------------------------- loading
def _load_document(path: Path) -> _GltfData:
    if not path.is_file():
        raise GltfTemplateError(f"{path}: no such file")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # pygltflib warns about extensions it ignores
            gltf = pygltflib.GLTF2().load(str(path))
    except Exception as exc:  # pygltflib raises various errors on broken files
        raise GltfTemplateError(f"{path}: not a readable glTF file ({exc})") from exc
    if gltf is None:
        raise GltfTemplateError(f"{path}: not a readable glTF file")
    return _GltfData(gltf, path.parent)


def _scene_nodes(gltf: pygltflib.GLTF2) -> set[int]:
    """Nodes of the active scene (all nodes if the file has no scene)."""
    if not gltf.scenes:
        return set(range(len(gltf.nodes)))
    scene = gltf.scenes[gltf.scene or 0]
    out: set[int] = set()
    stack = list(scene.nodes or [])
    while stack:
        n = stack.pop()
        if n not in out:
            out.add(n)
            stack.extend(gltf.nodes[n].children or [])
    return out


def _joint_names(gltf: pygltflib.GLTF2, joint_nodes: list[int]) -> list[str]:
    names: list[str] = []
    taken: set[str] = set()
    for k, n in enumerate(joint_nodes):
        base = gltf.nodes[n].name or f"joint{k}"
        name = base if base not in taken else f"{base}_node{n}"
        names.append(name)
        taken.add(name)
    return names


def _triangles(indices: np.ndarray, mode: int) -> np.ndarray:
    if mode == _TRIANGLES:
        return indices.reshape(-1, 3)
    i = np.arange(len(indices) - 2)
    if mode == _TRIANGLE_STRIP:  # glTF 2.0 "Meshes": (p_i, p_{i+1+i%2}, p_{i+2-i%2})
        return np.stack([indices[i], indices[i + 1 + i % 2], indices[i + 2 - i % 2]], axis=1)
    return np.stack([indices[i + 1], indices[i + 2], np.full_like(i, indices[0])], axis=1)


def _attribute(prim: pygltflib.Primitive, name: str) -> int | None:
    return getattr(prim.attributes, name, None)


def _present(prim: pygltflib.Primitive, name: str) -> int:
    """The accessor of an attribute that ``_attribute`` found."""
    index = _attribute(prim, name)
    assert index is not None
    return index


def _read_primitive(data: _GltfData, prim: pygltflib.Primitive, n_joints: int) -> dict:
    """Positions, triangles, dense weights (V, n_joints) or None, colours, part ids of one
    primitive."""
    if _attribute(prim, "POSITION") is None:
        raise GltfTemplateError("a skinned primitive has no POSITION")
    positions = data.accessor(_present(prim, "POSITION"))[:, :3].astype(np.float64)
    V = len(positions)
    indices = np.arange(V) if prim.indices is None else data.accessor(prim.indices).ravel()
    faces = _triangles(indices.astype(np.int64), prim.mode if prim.mode is not None else 4)
    weights = None
    k = 0
    while (
        _attribute(prim, f"JOINTS_{k}") is not None and _attribute(prim, f"WEIGHTS_{k}") is not None
    ):
        j = data.accessor(_present(prim, f"JOINTS_{k}")).astype(np.int64)
        w = data.accessor(_present(prim, f"WEIGHTS_{k}")).astype(np.float64)
        if j.shape != (V, 4) or w.shape != (V, 4):
            raise GltfTemplateError(f"JOINTS_{k}/WEIGHTS_{k}: expected ({V}, 4) each")
        if weights is None:
            weights = np.zeros((V, n_joints))
        used = w != 0.0
        if np.any(j[used] >= n_joints) or np.any(j < 0):
            raise GltfTemplateError(f"JOINTS_{k} names a joint outside the skin's {n_joints}")
        rows = np.broadcast_to(np.arange(V)[:, None], j.shape)
        np.add.at(weights, (rows[used], j[used]), w[used])
        k += 1
    colors = None
    if _attribute(prim, "COLOR_0") is not None:
        colors = data.accessor(_present(prim, "COLOR_0"))[:, :3].astype(np.float64)
    parts = None
    if _attribute(prim, PART_ATTRIBUTE) is not None:
        parts = data.accessor(_present(prim, PART_ATTRIBUTE)).ravel().astype(np.int64)
    base = None
    if prim.material is not None:
        pbr = data.gltf.materials[prim.material].pbrMetallicRoughness
        if pbr is not None and pbr.baseColorFactor is not None:
            base = tuple(float(c) for c in pbr.baseColorFactor)
    return {
        "positions": positions,
        "faces": faces,
        "weights": weights,
        "colors": colors,
        "parts": parts,
        "base_color": base,
    }


def _read_channels(data: _GltfData) -> tuple[list[str], dict[str, list[_Channel]]]:
    names: list[str] = []
    channels: dict[str, list[_Channel]] = {}
    for i, anim in enumerate(data.gltf.animations):
        name = anim.name or f"animation{i}"
        if name in channels:
            name = f"{name}_{i}"
        names.append(name)
        chans = []
        for ch in anim.channels:
            if ch.target.node is None or ch.target.path not in _PATHS:
                continue  # morph-target weights and extension targets do not move the skeleton
            sampler = anim.samplers[ch.sampler]
            times = data.accessor(sampler.input).ravel().astype(np.float64)
            values = data.accessor(sampler.output).astype(np.float64)
            chans.append(
                _Channel(
                    node=int(ch.target.node),
                    path=ch.target.path,
                    times=times,
                    values=values,
                    interpolation=sampler.interpolation or "LINEAR",
                )
            )
        channels[name] = chans
    return names, channels


def load_rig(path: str | Path, *, skin: int | None = None) -> GltfRig:
    """Read one skin of a rigged glTF 2.0 file (.glb, or .gltf with external or data-URI
    buffers) with all skinned meshes of the active scene that use it, merged.

    skin: index of the skin; by default the skin of the first skinned mesh node.
    Where the meshes carry no JOINTS_0/WEIGHTS_0, weights are computed by bone heat
    (worker.vision.body.bone_heat) on the bind mesh with bones between the bind-pose joint centres.
    """
    path = Path(path)
    data = _load_document(path)
    gltf = data.gltf
    parents_all = _node_parents(gltf)
    in_scene = _scene_nodes(gltf)
    skinned = [
        i
        for i, n in enumerate(gltf.nodes)
        if n.mesh is not None and n.skin is not None and i in in_scene
    ]
    skin, joint_nodes = _select_skin(path, gltf, skinned, skin)
    J = len(joint_nodes)

    node_trs, node_locals = _node_transforms(gltf)
    parents = _skin_parents(parents_all, joint_nodes)
    ibm = _inverse_bind_matrices(data, gltf.skins[skin], J)
    prims = _skinned_primitives(path, data, skinned, skin, J)

    bind_vertices, faces, weights, colors = _merge_primitives(prims, int(np.argmin(parents)))
    vertex_parts, part_names = _read_parts(gltf, skinned, skin, prims)
    names, channels = _read_channels(data)

    rig = GltfRig(
        joint_names=_joint_names(gltf, joint_nodes),
        joint_nodes=joint_nodes,
        parents=parents,
        node_local=node_locals[joint_nodes].copy(),
        inverse_bind=ibm,
        bind_vertices=bind_vertices,
        faces=faces,
        weights=weights if weights is not None else np.zeros((len(bind_vertices), J)),
        animations=names,
        node_parents=parents_all,
        node_locals=node_locals,
        colors=colors,
        vertex_parts=vertex_parts,
        part_names=part_names,
        joint_extras=[dict((gltf.nodes[n].extras or {}).get(EXTRAS_KEY, {})) for n in joint_nodes],
        base_color=next((p["base_color"] for p in prims if p["base_color"] is not None), None),
        source=str(path),
        _node_trs=node_trs,
        _channels=channels,
    )
    if weights is None:
        rig.weights = _bone_heat_bind_weights(rig)
        rig.weights_source = "bone_heat"
    return rig


def _select_skin(
    path: Path, gltf: pygltflib.GLTF2, skinned: list[int], skin: int | None
) -> tuple[int, list[int]]:
    """The skin to read (by default that of the first skinned mesh node of the scene) and
    its joint nodes, checked: at least one, none repeated."""
    if not gltf.skins:
        raise GltfTemplateError(f"{path}: the file has no skin (not a rigged model)")
    if skin is None:
        if not skinned:
            raise GltfTemplateError(f"{path}: no node of the scene has a skinned mesh")
        skin = int(gltf.nodes[skinned[0]].skin)
    if not 0 <= skin < len(gltf.skins):
        raise GltfTemplateError(f"{path}: skin {skin} out of range ({len(gltf.skins)} skins)")
    sk = gltf.skins[skin]
    joint_nodes = [int(j) for j in sk.joints]
    if not joint_nodes or len(set(joint_nodes)) != len(joint_nodes):
        raise GltfTemplateError(f"{path}: skin {skin} has no joints or repeats a joint")
    return skin, joint_nodes


def _inverse_bind_matrices(data: _GltfData, sk: pygltflib.Skin, J: int) -> np.ndarray:
    """The skin's inverse bind matrices (J, 4, 4) (identity when absent, as glTF says)."""
    if sk.inverseBindMatrices is None:
        ibm = np.repeat(np.eye(4)[None], J, axis=0)  # glTF: identity when absent
    else:
        ibm = data.accessor(sk.inverseBindMatrices)
        if ibm.shape != (J, 4, 4):
            raise GltfTemplateError(f"inverseBindMatrices: expected ({J}, 4, 4), got {ibm.shape}")
    return ibm


def _skinned_primitives(
    path: Path, data: _GltfData, skinned: list[int], skin: int, J: int
) -> list[dict]:
    """The triangle primitives (``_read_primitive``) of the mesh nodes that the skin drives,
    each distinct primitive once; points and lines are skipped."""
    gltf = data.gltf
    prims, seen = [], set()
    for n in skinned:
        if gltf.nodes[n].skin != skin:
            continue
        for prim in gltf.meshes[gltf.nodes[n].mesh].primitives:
            mode = prim.mode if prim.mode is not None else _TRIANGLES
            if mode not in (_TRIANGLES, _TRIANGLE_STRIP, _TRIANGLE_FAN):
                continue  # points and lines have no surface
            key = (prim.indices, mode, tuple(sorted(prim.attributes.__dict__.items(), key=str)))
            if key in seen:
                continue
            seen.add(key)
            prims.append(_read_primitive(data, prim, J))
    if not prims:
        raise GltfTemplateError(f"{path}: skin {skin} drives no triangle mesh")
    return prims


def _node_transforms(gltf: pygltflib.GLTF2) -> tuple[tuple, np.ndarray]:
    """Node TRS as loaded ((n, 3), (n, 4), (n, 3), matrices or None) and locals (n, 4, 4)."""
    trs = [_node_trs(n) for n in gltf.nodes]
    t_all = np.array([x[0] for x in trs]).reshape(-1, 3)
    r_all = np.array([x[1] for x in trs]).reshape(-1, 4)
    s_all = np.array([x[2] for x in trs]).reshape(-1, 3)
    matrices = [x[3] for x in trs]
    node_locals = trs_matrix(t_all, r_all, s_all).reshape(-1, 4, 4)
    for i, m in enumerate(matrices):
        if m is not None:
            node_locals[i] = m
    return (t_all, r_all, s_all, matrices), node_locals


def _skin_parents(node_parents: np.ndarray, joint_nodes: list[int]) -> np.ndarray:
    """(J,) parent of each joint: its nearest ancestor node that is a joint of the skin."""
    slot = {n: k for k, n in enumerate(joint_nodes)}
    parents = np.full(len(joint_nodes), -1, dtype=np.int64)
    for k, n in enumerate(joint_nodes):
        p = node_parents[n]
        while p >= 0 and p not in slot:
            p = node_parents[p]
        parents[k] = slot[p] if p >= 0 else -1
    return parents


def _merge_primitives(prims: list[dict], root: int):
    """Concatenate primitives (faces offset per primitive). Returns bind vertices (V, 3),
    faces (F, 3), weights (V, J) with rows normalised (a row without weight goes to joint
    ``root``) or None where the file has none, colours (V, 3) or None (primitives without
    COLOR_0 take their material's base colour)."""
    offsets = np.cumsum([0] + [len(p["positions"]) for p in prims])
    vertices = np.concatenate([p["positions"] for p in prims])
    faces = np.concatenate([p["faces"] + o for p, o in zip(prims, offsets[:-1], strict=True)])
    has_weights = [p["weights"] is not None for p in prims]
    weights = None
    if all(has_weights):
        weights = np.concatenate([p["weights"] for p in prims])
        weights[weights.sum(axis=1) < MIN_WEIGHT_SUM, root] = 1.0
        weights /= weights.sum(axis=1, keepdims=True)
    elif any(has_weights):
        raise GltfTemplateError("some skinned primitives have weights and some have none")
    colors = None
    if any(p["colors"] is not None for p in prims):
        colors = np.concatenate(
            [
                p["colors"]
                if p["colors"] is not None
                else np.tile((p["base_color"] or (1.0, 1.0, 1.0))[:3], (len(p["positions"]), 1))
                for p in prims
            ]
        )
    return vertices, faces, weights, colors


def _read_parts(
    gltf: pygltflib.GLTF2, skinned: list[int], skin: int, prims: list[dict]
) -> tuple[np.ndarray | None, tuple[str, ...] | None]:
    """Per-vertex part ids and part names written by worker.vision.body.gltf_writer, if present on
    every primitive (the names in the meshes' extras must agree)."""
    if not all(p["parts"] is not None for p in prims):
        return None, None
    names = None
    for n in skinned:
        if gltf.nodes[n].skin != skin:
            continue
        extras = gltf.meshes[gltf.nodes[n].mesh].extras or {}
        mesh_names = extras.get(EXTRAS_KEY, {}).get("part_names")
        if mesh_names is None or (names is not None and tuple(mesh_names) != names):
            return None, None
        names = tuple(str(x) for x in mesh_names)
    parts = np.concatenate([p["parts"] for p in prims])
    if names is None or (parts.size and (parts.min() < 0 or parts.max() >= len(names))):
        return None, None
    return parts, names


def _bind_bone_segments(rig: GltfRig) -> np.ndarray:
    """(J, 2, 3) bones in the bind pose: joint centre inv(IBM_j) to the mean of its children."""
    centres = np.linalg.inv(rig.inverse_bind)[:, :3, 3]
    seg = np.repeat(centres[:, None, :], 2, axis=1)
    for j in range(rig.n_joints):
        kids = np.flatnonzero(rig.parents == j)
        if kids.size:
            seg[j, 1] = centres[kids].mean(axis=0)
    return seg


def _bone_heat_bind_weights(rig: GltfRig) -> np.ndarray:
    from worker.vision.body.bone_heat import bone_heat_weights

    w = bone_heat_weights(rig.bind_vertices, rig.faces, _bind_bone_segments(rig), as_dense=True)
    return np.asarray(w, dtype=np.float64)


# --------------------------------------------------------------------------- template
def _template_order(parents: np.ndarray) -> list[int]:
    """Rig joints in an order with parents first, as close to the skin order as possible
    (Kahn's algorithm taking the lowest skin index available): the skin order itself when it
    is already topological."""
    children: list[list[int]] = [[] for _ in parents]
    for j, p in enumerate(parents):
        if p >= 0:
            children[p].append(j)
    ready = [j for j, p in enumerate(parents) if p < 0]
    heapq.heapify(ready)
    out = []
    while ready:
        j = heapq.heappop(ready)
        out.append(j)
        for c in children[j]:
            heapq.heappush(ready, c)
    return out


def rotation_part(A: np.ndarray) -> np.ndarray:
    """Rotation of a 3x3 linear map with scale removed (polar decomposition A = U P); a mirror
    (det < 0) is undone by flipping the frame's z axis. A: (3, 3). Returns (3, 3)."""
    U, _ = polar(np.asarray(A, dtype=np.float64))
    if np.linalg.det(U) < 0:
        U = U @ np.diag([1.0, 1.0, -1.0])
    return U


def _unique_name(base: str, taken: set[str]) -> str:
    name, k = base, 1
    while name in taken:
        name, k = f"{base}_{k}", k + 1
    return name


def template_from_rig(
    rig: GltfRig, name: str, *, dof_per_joint: int = DEFAULT_DOF_PER_JOINT
) -> BodyTemplate:
    """BodyTemplate whose reference pose is the rig as loaded (see :func:`load_template`)."""
    if not 0 <= dof_per_joint <= 3:
        raise GltfTemplateError(f"dof_per_joint: expected 0..3, got {dof_per_joint}")
    G_rig = rig.reference_globals()
    order = _template_order(rig.parents)
    roots = [r for r in order if rig.parents[r] < 0]
    virtual = len(roots) > 1
    rig_of = ([-1] if virtual else []) + order
    slot = {r: i for i, r in enumerate(rig_of) if r >= 0}
    G_ref = np.empty((len(rig_of), 4, 4))
    joints: list[Joint] = []
    taken = set(rig.joint_names)
    for i, r in enumerate(rig_of):
        if r < 0:  # virtual root at the first skin root, axes of the world
            G_ref[i] = rigid_transform(np.eye(3), G_rig[roots[0], :3, 3])
            joints.append(Joint(_unique_name(VIRTUAL_ROOT_NAME, taken), -1, G_ref[i, :3, 3].copy()))
            continue
        G_ref[i] = G_rig[r]
        parent = -1 if rig.parents[r] < 0 and not virtual else slot.get(int(rig.parents[r]), 0)
        joints.append(_template_joint(rig, r, parent, G_rig, dof_per_joint))
    skeleton = Skeleton(joints)
    weights, bind_transforms = _template_weights(rig, skeleton.n_joints, rig_of, G_rig)
    vertices = rig.skin_lbs(G_rig)
    part_names, vertex_parts = _template_parts(rig, skeleton, weights, rig_of)
    metadata = {
        "source": rig.source,
        "rig_joint_of": rig_of,
        "n_rig_joints": rig.n_joints,
        "reference_globals": G_ref,
        "gltf_nodes": [rig.joint_nodes[r] if r >= 0 else -1 for r in rig_of],
        "animations": list(rig.animations),
        "weights_source": rig.weights_source,
        "base_color": rig.base_color,
    }
    return BodyTemplate(
        name=name,
        skeleton=skeleton,
        vertices=vertices,
        faces=rig.faces,
        weights=weights,
        part_names=part_names,
        vertex_parts=vertex_parts,
        colors=rig.colors,
        bind_vertices=rig.bind_vertices.copy(),
        bind_transforms=bind_transforms,
        metadata=metadata,
    )


def _template_joint(
    rig: GltfRig, r: int, parent: int, G_rig: np.ndarray, dof_per_joint: int
) -> Joint:
    """The template joint of rig joint r under template joint ``parent``, at its reference
    global G_rig[r] (4, 4) (metres): DoF axes, limits (radians), tip and reference angles
    from the joint's extras when our writer wrote them, else ``dof_per_joint`` axes of the
    world (none for a root)."""
    extras = rig.joint_extras[r] if r < len(rig.joint_extras) else {}
    if "dof" in extras:  # written by worker.vision.body.gltf_writer (empty lists are dropped)
        axes = np.asarray(extras.get("axes") or [], dtype=np.float64).reshape(-1, 3)
        if len(axes) != int(extras["dof"]):
            raise GltfTemplateError(f"joint {rig.joint_names[r]!r}: extras axes != dof")
    else:
        axes = np.zeros((0, 3)) if parent < 0 else np.eye(3)[:dof_per_joint]
    limits = extras.get("limits")
    if limits is not None:
        limits = np.array(
            [[-np.inf if a is None else a, np.inf if b is None else b] for a, b in limits],
            dtype=np.float64,
        ).reshape(-1, 2)
    tip = extras.get("tip")
    reference_angles = extras.get("reference_angles")
    return Joint(
        name=rig.joint_names[r],
        parent=parent,
        position=G_rig[r, :3, 3].copy(),
        orientation=rotation_part(G_rig[r, :3, :3]),
        axes=axes,
        limits=limits,
        tip=None if tip is None else np.asarray(tip, dtype=np.float64),
        reference_angles=None
        if reference_angles is None
        else np.asarray(reference_angles, dtype=np.float64).reshape(-1),
    )


def _template_weights(
    rig: GltfRig, J: int, rig_of: list[int], G_rig: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Skinning weights (V, J) in template joint order (rig_of: the rig joint of every
    template joint, -1 for a virtual root) and the bind transforms (J, 4, 4) G_rig @ IBM."""
    V = len(rig.bind_vertices)
    weights = np.zeros((V, J))
    bind_transforms = np.repeat(np.eye(4)[None], J, axis=0)
    for i, r in enumerate(rig_of):
        if r >= 0:
            weights[:, i] = rig.weights[:, r]
            bind_transforms[i] = G_rig[r] @ rig.inverse_bind[r]
    return weights, bind_transforms


def _template_parts(
    rig: GltfRig, skeleton: Skeleton, weights: np.ndarray, rig_of: list[int]
) -> tuple[tuple[str, ...], np.ndarray]:
    """Part labels: as written by our writer; else the human template's parts (BODY_PARTS) where
    every skin joint is named like a human-skeleton joint; else one part per joint (part_names =
    template joint names), each vertex in the part of its dominant bone."""
    if rig.vertex_parts is not None and rig.part_names is not None:
        return rig.part_names, rig.vertex_parts.copy()
    dominant = np.argmax(weights, axis=1)
    if all(n in PART_OF_JOINT for n, r in zip(skeleton.names, rig_of, strict=True) if r >= 0):
        part_of = np.array(
            [BODY_PARTS.index(PART_OF_JOINT.get(n, "pelvis")) for n in skeleton.names], np.int64
        )
        return BODY_PARTS, part_of[dominant]
    return tuple(skeleton.names), dominant.astype(np.int64)


def load_template(
    path: str | Path, name: str | None = None, *, dof_per_joint: int = DEFAULT_DOF_PER_JOINT
) -> BodyTemplate:
    """A BodyTemplate from a rigged glTF 2.0 file (paper Sec. 4 body model).

    Reference pose (Theta = 0) = the file's node transforms as loaded; one skeleton Joint per
    skin joint (position = translation of G_j^ref, orientation = rotation of G_j^ref without
    scale, polar decomposition), identity axes with ``dof_per_joint`` (0..3, x then y then z)
    rotational DoF for non-root joints, none for the root (which moves by the 6-DoF root twist);
    axes, limits and tips stored by worker.vision.body.gltf_writer in node extras take precedence.
    Several skin roots get a virtual root joint (``VIRTUAL_ROOT_NAME``, 0 DoF, no weight).
    vertices = glTF skinning at the reference pose (V, 3), units of the file (metres for our
    bundles); bind_vertices and bind_transforms S_j = G_j^ref @ IBM_j are set, so that
    ``template.pose`` skins exactly like glTF. Weights come from the file (all influence sets,
    rows normalised) or from bone heat. Parts: see :func:`_template_parts`.

    metadata: "rig_joint_of" (template joint -> skin joint, -1 virtual), "reference_globals"
    (J, 4, 4) G_j^ref with scale, "gltf_nodes", "animations", "weights_source", "source".
    """
    path = Path(path)
    return template_from_rig(load_rig(path), name or path.stem, dof_per_joint=dof_per_joint)


# --------------------------------------------------------------------------- rig pose -> Theta
def reference_globals(template: BodyTemplate) -> np.ndarray:
    """The template's joint transforms in the reference pose, (J, 4, 4): the rig's own when it
    recorded them, else those of the skeleton's orientations and positions."""
    G = template.metadata.get("reference_globals")
    if G is None:
        sk = template.skeleton
        return rigid_transform(sk.orientations, sk.positions)
    return np.asarray(G, dtype=np.float64)


def joint_transforms_from_rig(template: BodyTemplate, joint_globals: np.ndarray) -> np.ndarray:
    """T_j = G_j(t) @ inv(G_j^ref) for every template joint: (J_template, 4, 4).

    joint_globals: (J_rig, 4, 4) rig joint globals (GltfRig order; the template's joint order
    for a template that did not come from a rig). A virtual root takes the transform of the
    first skin root.
    """
    sk = template.skeleton
    rig_of = list(template.metadata.get("rig_joint_of", range(sk.n_joints)))
    n_rig = int(template.metadata.get("n_rig_joints", sk.n_joints))
    joint_globals = np.asarray(joint_globals, dtype=np.float64)
    if joint_globals.shape != (n_rig, 4, 4):
        raise GltfTemplateError(
            f"joint_globals: expected ({n_rig}, 4, 4), got {joint_globals.shape}"
        )
    G_ref = reference_globals(template)
    T = np.empty((sk.n_joints, 4, 4))
    for i, r in enumerate(rig_of):
        if r >= 0:
            T[i] = joint_globals[r] @ np.linalg.inv(G_ref[i])
    for i, r in enumerate(rig_of):
        if r < 0:
            first = next(k for k in range(sk.n_joints) if rig_of[k] >= 0 and sk.parents[k] == i)
            T[i] = T[first]
    return T


def _axis_rotations(angles: np.ndarray, axes: np.ndarray) -> np.ndarray:
    """prod_k exp(angle_k [axis_k]) as a (3, 3) matrix (rotations about the joint's axes)."""
    R = np.eye(3)
    for a, ax in zip(angles, axes, strict=True):
        R = R @ Rotation.from_rotvec(a * ax).as_matrix()
    return R


def angles_for_axes(R_local: np.ndarray, axes: np.ndarray) -> np.ndarray:
    """Angles (radians) with prod_k exp(a_k [axis_k]) = R_local, for 0..3 unit axes (n, 3) in
    the joint frame.

    Three orthonormal axes: exact, by intrinsic Euler angles in the frame of the axes (for the
    identity axes x, y, z: scipy 'XYZ', since exp(a1 x) exp(a2 y) exp(a3 z) = Rx Ry Rz).
    Otherwise (1 or 2 axes, or skew axes): least squares in the rotation matrix entries,
    started from the rotation vector projected on the axes.
    """
    axes = np.asarray(axes, dtype=np.float64).reshape(-1, 3)
    n = len(axes)
    if n == 0:
        return np.zeros(0)
    if n == 3 and np.allclose(axes @ axes.T, np.eye(3), atol=ORTHONORMAL_TOL):
        A = axes.T.copy()
        sign = 1.0
        if np.linalg.det(A) < 0:  # left-handed axes: use -axis_3 and negate its angle
            A[:, 2] *= -1.0
            sign = -1.0
        with warnings.catch_warnings():
            # At gimbal lock scipy sets the third angle to 0; the angles still compose to R.
            warnings.filterwarnings("ignore", message="Gimbal lock detected")
            a = Rotation.from_matrix(A.T @ R_local @ A).as_euler("XYZ")
        return np.array([a[0], a[1], sign * a[2]])
    from scipy.optimize import least_squares

    start = np.linalg.lstsq(axes.T, Rotation.from_matrix(R_local).as_rotvec(), rcond=None)[0]
    fit = least_squares(lambda a: (_axis_rotations(a, axes) - R_local).ravel(), start)
    return fit.x


def rig_pose_to_theta(template: BodyTemplate, joint_globals: np.ndarray) -> np.ndarray:
    """Pose vector Theta (D,) of ``template`` for a rig pose with joint globals G_j(t).

    joint_globals: (J_rig, 4, 4), e.g. ``rig.globals_at(animation, t)``. T_j = G_j(t) @
    inv(G_j^ref) (joint_transforms_from_rig); the root twist is log(T_root) (rotation part made
    orthonormal); each other joint's rotation relative to its parent, inv(R_parent^fk) @ R_j,
    expressed in the joint frame O_j^T (.) O_j, is decomposed into the joint's axes
    (angles_for_axes). Parents are taken as posed by the angles already found, so rotation errors
    of joints with fewer than 3 DoF do not accumulate. Joint translations and scale changes are
    not representable: see :func:`pose_residual_m`.
    """
    sk = template.skeleton
    T = joint_transforms_from_rig(template, joint_globals)
    theta = np.zeros(sk.n_dof)
    theta[:ROOT_DOF] = log_twist(rigid_transform(rotation_part(T[0, :3, :3]), T[0, :3, 3]))
    R_fk = np.empty((sk.n_joints, 3, 3))
    R_fk[0] = exp_twist(theta[:ROOT_DOF])[:3, :3]
    for i in range(1, sk.n_joints):
        j = sk.joints[i]
        O = sk.orientations[i]
        R_rel = R_fk[j.parent].T @ rotation_part(T[i, :3, :3])
        # A joint with reference angles a0 moves by L(a0)^-1 L(a0 + theta) (worker.vision.body.skeleton).
        a0 = np.zeros(j.n_dof) if j.reference_angles is None else np.asarray(j.reference_angles)
        L0 = _axis_rotations(a0, j.axes)
        angles = angles_for_axes(L0 @ O.T @ R_rel @ O, j.axes)
        theta[sk.dof_slices[i]] = angles - a0
        R_fk[i] = R_fk[j.parent] @ O @ L0.T @ _axis_rotations(angles, j.axes) @ O.T
    return theta


def pose_residual_m(template: BodyTemplate, joint_globals: np.ndarray, theta: np.ndarray) -> float:
    """Largest distance (file units, metres for our bundles) between where the twist pose
    ``theta`` and the rig transforms T_j put the two ends of any bone (joint centre and bone end
    of Skeleton.bone_segments): what the twists cannot represent (joint translations, scale)."""
    T = joint_transforms_from_rig(template, joint_globals)
    F = template.skeleton.forward_kinematics(theta)
    seg = template.skeleton.bone_segments()  # (J, 2, 3)
    diff = F - T
    err = np.einsum("jab,jkb->jka", diff[:, :3, :3], seg) + diff[:, None, :3, 3]
    return float(np.linalg.norm(err, axis=-1).max())


def pose_from_rig_globals(
    template: BodyTemplate, joint_globals: np.ndarray, method: SkinningMethod = "lbs"
) -> np.ndarray:
    """Surface (V, 3) posed with the rig transforms T_j directly (joint translations included):
    the bind mesh skinned with T_j @ S_j, or the reference mesh with T_j if there is no bind."""
    T = joint_transforms_from_rig(template, joint_globals)
    if template.bind_vertices is not None and template.bind_transforms is not None:
        return skin(template.bind_vertices, template.weights, T @ template.bind_transforms, method)
    return skin(template.vertices, template.weights, T, method)
