"""``result.glb``: the capture as one glTF 2.0 binary (skinned, animated, refined surfaces).

Per person (glTF 2.0 specification, "Skins", "Morph Targets", "Animations"):

* one node per template joint, named ``<pid>_<joint>``, hierarchy of the skeleton, local TRS of
  the reference pose; one skin whose bind pose is the reference pose (IBM_j = inv(C @ G_j^ref),
  G_j^ref the rigid reference joint frame);
* one skinned mesh (POSITION = C @ reference vertices, NORMAL, JOINTS_0 / WEIGHTS_0 = the 4
  largest template weights) with a distinct material (the person's label-map colour);
* the refined surface of every frame as one morph target (POSITION deltas): target f is chosen
  so that glTF linear blend skinning of (bind + delta_f) at frame f's joints gives exactly the
  refined vertices s_f: with A_v = sum_j w_vj T_j(f) (T_j of eq. (2), weights as written),
  delta_f,v = C @ (inv(A_v) s_f,v - v_ref) (inverse skinning: no library does it);
* channels of one animation ``capture``: per joint translation + rotation (LINEAR, local =
  inv(parent_global) @ global, global = C @ T_j(theta_f) @ G_j^ref) and the mesh's morph weights
  (one-hot per frame, LINEAR, a sparse accessor: F values stored, not F^2), key times = frame
  index / fps, seconds.

C rotates the calibration's ``up`` onto glTF's +y (metres kept). Size per person and frame:
12 bytes per vertex of morph target (72 kB for the 5 996-vertex human template), 28 bytes per
joint of animation, 8 bytes of sparse morph weights: about 7.2 MB per person per 100 frames,
plus the one-off mesh (about 0.4 MB).
Our data sits in ``asset.extras["troupe"]``: ``up``, ``to_y_up`` (C, row-major) and per person
the joint node indices, so :func:`read_joint_tracks` can undo C.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pygltflib
from scipy.spatial.transform import Rotation

from api.tracks import TracksDocument
from worker.vision.body.gltf_writer import top_weights
from worker.vision.body.template import BodyTemplate
from worker.vision.body.twists import rigid_transform
from worker.vision.export.tracks_io import TracksError, person_arrays
from worker.vision.render.colorize import person_palette

#: Key of our data in the asset's extras.
EXTRAS_KEY = "troupe"
#: Generator string of the asset.
GENERATOR = "troupe gltf_result"
#: Frame rate used when tracks.json has none, frames per second.
DEFAULT_FPS = 25.0
#: Skinning influences per vertex written.
MAX_INFLUENCES = 4
#: Material (dimensionless): matte, non-metallic.
METALLIC_FACTOR = 0.0
ROUGHNESS_FACTOR = 0.8
#: Below this |det| the blended skinning matrix of a vertex is treated as singular (no delta).
SINGULAR_DET = 1e-9

_FLOAT, _USHORT, _UINT = 5126, 5123, 5125
_ARRAY_BUFFER, _ELEMENT_ARRAY_BUFFER = 34962, 34963


def up_to_y_rotation(up) -> np.ndarray:
    """(3, 3) rotation C with C @ up = +y (the smallest such rotation; z-up gives
    (x, y, z) -> (x, z, -y)). up: (3,) any length > 0."""
    up = np.asarray(up, dtype=np.float64).reshape(-1)
    if up.shape != (3,) or not np.linalg.norm(up) > 0:
        raise TracksError(f"up: expected a non-zero (3,) vector, got {up!r}")
    up = up / np.linalg.norm(up)
    if np.dot(up, [0.0, 1.0, 0.0]) < -1.0 + 1e-12:  # antiparallel: half turn about x
        return np.diag([1.0, -1.0, -1.0])
    R, _ = Rotation.align_vectors([[0.0, 1.0, 0.0]], [up])
    return R.as_matrix()


class _Blob:
    """Binary chunk under construction: one buffer view + accessor per array."""

    def __init__(self, gltf: pygltflib.GLTF2):
        self.gltf = gltf
        self.data = bytearray()

    def add(self, array: np.ndarray, component: int, type_: str, *, target=None, bounds=False):
        array = np.ascontiguousarray(array)
        offset = len(self.data)
        raw = array.tobytes()
        self.data += raw + b"\0" * (-len(raw) % 4)
        self.gltf.bufferViews.append(
            pygltflib.BufferView(buffer=0, byteOffset=offset, byteLength=len(raw), target=target)
        )
        flat = array.reshape(array.shape[0], -1)
        self.gltf.accessors.append(
            pygltflib.Accessor(
                bufferView=len(self.gltf.bufferViews) - 1,
                componentType=component,
                count=int(array.shape[0]),
                type=type_,
                min=[float(v) for v in flat.min(axis=0)] if bounds else None,
                max=[float(v) for v in flat.max(axis=0)] if bounds else None,
            )
        )
        return len(self.gltf.accessors) - 1

    def add_one_hot(self, n: int) -> int:
        """A float SCALAR accessor of n * n values, row k = one-hot k (the morph weights of n
        keys with n targets), stored sparse: n indices k * (n + 1) and n ones, O(n) bytes
        instead of O(n^2) (glTF 2.0 "Sparse Accessors": no bufferView means zeros)."""
        indices = (np.arange(n, dtype=np.uint32) * np.uint32(n + 1)).reshape(n, 1)
        ones = np.ones((n, 1), dtype=np.float32)
        views = []
        for array in (indices, ones):
            offset = len(self.data)
            raw = array.tobytes()
            self.data += raw + b"\0" * (-len(raw) % 4)
            self.gltf.bufferViews.append(
                pygltflib.BufferView(buffer=0, byteOffset=offset, byteLength=len(raw))
            )
            views.append(len(self.gltf.bufferViews) - 1)
        self.gltf.accessors.append(
            pygltflib.Accessor(
                byteOffset=None,  # no bufferView: the offset must be absent
                componentType=_FLOAT,
                count=n * n,
                type="SCALAR",
                sparse=pygltflib.Sparse(
                    count=n,
                    indices=pygltflib.AccessorSparseIndices(
                        bufferView=views[0], componentType=_UINT
                    ),
                    values=pygltflib.AccessorSparseValues(bufferView=views[1]),
                ),
            )
        )
        return len(self.gltf.accessors) - 1


def _quaternions(R: np.ndarray) -> np.ndarray:
    """(N, 4) unit quaternions (x, y, z, w) of (N, 3, 3) rotations, sign-continuous in N."""
    q = Rotation.from_matrix(R).as_quat()
    for i in range(1, len(q)):
        if np.dot(q[i], q[i - 1]) < 0:
            q[i] = -q[i]
    return q


def _inverse_skinning_deltas(
    template: BodyTemplate, weights: np.ndarray, transforms: np.ndarray, surface: np.ndarray
) -> np.ndarray:
    """(V, 3) bind-space deltas d with LBS(v_ref + d; transforms) = surface (world frame).

    weights: (V, J) as written; transforms: (J, 4, 4) T_j; surface: (V, 3) metres.
    """
    A = np.einsum("vj,jab->vab", weights, transforms)  # (V, 4, 4) blended skinning matrices
    M, t = A[:, :3, :3], A[:, :3, 3]
    ok = np.abs(np.linalg.det(M)) > SINGULAR_DET
    rest = template.vertices.copy()
    rest[ok] = np.linalg.solve(M[ok], (surface[ok] - t[ok])[..., None])[..., 0]
    return rest - template.vertices


def _person_color(k: int) -> list[float]:
    rgb = person_palette()[k + 1].astype(np.float64) / 255.0
    return [float(c) for c in rgb] + [1.0]


class _Channels:
    """The animation ``capture`` under construction: LINEAR samplers keyed at ``time_acc``
    (the accessor of the F key times, seconds), one channel per animated node property."""

    def __init__(self, blob: _Blob, time_acc: int):
        self.blob = blob
        self.time_acc = time_acc
        self.animation = pygltflib.Animation(name="capture", channels=[], samplers=[])

    def add(self, node: int, path: str, values, type_: str, *, one_hot: int = 0) -> None:
        """Animate ``path`` ("translation", "rotation" or "weights") of ``node`` with values
        (F, n) float, or with one-hot morph weights of ``one_hot`` targets (sparse)."""
        blob, animation = self.blob, self.animation
        if one_hot:
            out = blob.add_one_hot(one_hot)
        else:
            out = blob.add(values.astype(np.float32), _FLOAT, type_)
        animation.samplers.append(
            pygltflib.AnimationSampler(input=self.time_acc, output=out, interpolation="LINEAR")
        )
        animation.channels.append(
            pygltflib.AnimationChannel(
                sampler=len(animation.samplers) - 1,
                target=pygltflib.AnimationChannelTarget(node=node, path=path),
            )
        )


def result_gltf(
    tracks: TracksDocument,
    surfaces: dict[str, np.ndarray],
    templates: dict[str, BodyTemplate],
) -> pygltflib.GLTF2:
    """The result document (module docstring) with its binary blob attached.

    surfaces: {pid: (F, V, 3)} refined vertices, metres, world frame (a person without a
    surface gets the skinned template); templates: {pid: BodyTemplate} the persons were
    tracked with. Persons are written in sorted id order; person k gets person_palette()[k+1].
    """
    C = up_to_y_rotation(tracks.up)
    fps = float(tracks.fps or DEFAULT_FPS)
    times = np.array([f.index for f in tracks.frames], dtype=np.float32) / np.float32(fps)
    F = len(tracks.frames)
    if F == 0:
        raise TracksError("tracks.json has no frames")
    gltf = pygltflib.GLTF2(asset=pygltflib.Asset(version="2.0", generator=GENERATOR))
    blob = _Blob(gltf)
    time_acc = blob.add(times.reshape(F, 1), _FLOAT, "SCALAR", bounds=True)
    channels = _Channels(blob, time_acc)
    scene_nodes: list[int] = []
    persons_extras = {}
    for k, pid in enumerate(sorted(tracks.persons)):
        if pid not in templates:
            raise TracksError(f"no template for person {pid!r}")
        persons_extras[pid] = _write_person(
            gltf, blob, channels, scene_nodes, tracks, pid, k, templates[pid], surfaces.get(pid), C
        )
    gltf.animations.append(channels.animation)
    gltf.scenes.append(pygltflib.Scene(name="capture", nodes=scene_nodes))
    gltf.scene = 0
    gltf.asset.extras = {
        EXTRAS_KEY: {
            "up": [float(v) for v in tracks.up],
            "to_y_up": C.tolist(),
            "fps": fps,
            "persons": persons_extras,
        }
    }
    gltf.buffers.append(pygltflib.Buffer(byteLength=len(blob.data)))
    gltf.set_binary_blob(bytes(blob.data))
    return gltf


def _write_person(
    gltf: pygltflib.GLTF2,
    blob: _Blob,
    channels: _Channels,
    scene_nodes: list[int],
    tracks: TracksDocument,
    pid: str,
    k: int,
    template: BodyTemplate,
    surface: np.ndarray | None,
    C: np.ndarray,
) -> dict:
    """One person (module docstring): animated joint nodes, the skinned mesh with one morph
    target per frame, its material and skin; the root and mesh nodes join ``scene_nodes``.

    surface: (F, V, 3) refined vertices, metres, world frame, or None. C: (3, 3) up -> +y.
    Returns the person's entry of ``asset.extras["troupe"]["persons"]``.
    """
    C4 = rigid_transform(C, np.zeros(3))
    F = len(tracks.frames)
    sk = template.skeleton
    info = tracks.persons[pid]
    if list(info.joint_names) != list(sk.names) or len(info.dof_names) != sk.n_dof:
        raise TracksError(f"person {pid!r}: tracks.json does not match the template's skeleton")
    theta, _, _ = person_arrays(tracks, pid)
    T = sk.forward_kinematics(theta)  # (F, J, 4, 4)
    G_ref, L_ref, L = _joint_locals(sk, C4, T)
    base = len(gltf.nodes)
    J = sk.n_joints
    _write_joint_nodes(gltf, channels, pid, sk, L_ref, L)
    scene_nodes += [base + j for j, joint in enumerate(sk.joints) if joint.parent < 0]

    ibm_acc, attributes, dense = _write_skinned_attributes(blob, template, C, C4, G_ref)
    targets = _write_morph_targets(blob, pid, template, dense, T, surface, F, C)
    mesh_node = _write_mesh(
        gltf, blob, tracks, pid, k, template, attributes, targets, ibm_acc, base
    )
    scene_nodes.append(mesh_node)
    if targets:
        channels.add(mesh_node, "weights", None, "SCALAR", one_hot=F)
    return {
        "joint_nodes": list(range(base, base + J)),
        "joint_names": list(sk.names),
        "mesh_node": mesh_node,
    }


def _joint_locals(sk, C4: np.ndarray, T: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Joint frames of the glTF node hierarchy, y-up: G_ref (J, 4, 4) the rigid reference
    joint frames, L_ref (J, 4, 4) their local transforms (the bind pose) and L (F, J, 4, 4)
    the animated locals inv(parent_global) @ global, global = C @ T_j(theta_f) @ G_j^ref
    (T: (F, J, 4, 4), eq. (2)); translations in metres."""
    G_ref = rigid_transform(sk.orientations, sk.positions)  # (J, 4, 4)
    G = C4 @ T @ G_ref  # posed joint globals, y-up
    J = sk.n_joints
    L_ref = np.empty((J, 4, 4))
    L = np.empty_like(G)
    for j, joint in enumerate(sk.joints):
        if joint.parent < 0:
            L_ref[j] = C4 @ G_ref[j]
            L[:, j] = G[:, j]
        else:
            L_ref[j] = np.linalg.inv(G_ref[joint.parent]) @ G_ref[j]
            L[:, j] = np.linalg.inv(G[:, joint.parent]) @ G[:, j]
    return G_ref, L_ref, L


def _write_joint_nodes(
    gltf: pygltflib.GLTF2, channels: _Channels, pid: str, sk, L_ref: np.ndarray, L: np.ndarray
) -> None:
    """One node ``<pid>_<joint>`` per joint in skeleton order, with the bind-pose local TRS
    L_ref (J, 4, 4), and its translation and rotation channels from L (F, J, 4, 4)."""
    base = len(gltf.nodes)
    for j, joint in enumerate(sk.joints):
        gltf.nodes.append(
            pygltflib.Node(
                name=f"{pid}_{joint.name}",
                children=[base + int(c) for c in sk.children[j]],
                translation=[float(v) for v in L_ref[j, :3, 3]],
                rotation=[float(v) for v in _quaternions(L_ref[j : j + 1, :3, :3])[0]],
            )
        )
        channels.add(base + j, "translation", L[:, j, :3, 3], "VEC3")
        channels.add(base + j, "rotation", _quaternions(L[:, j, :3, :3]), "VEC4")


def _write_skinned_attributes(
    blob: _Blob, template: BodyTemplate, C: np.ndarray, C4: np.ndarray, G_ref: np.ndarray
) -> tuple[int, pygltflib.Attributes, np.ndarray]:
    """The skin's inverse bind matrices IBM_j = inv(C @ G_j^ref) and the mesh attributes:
    POSITION = C @ reference vertices (metres), NORMAL, JOINTS_0 / WEIGHTS_0 = the
    MAX_INFLUENCES largest template weights (renormalised in float32).
    Returns (IBM accessor, attributes, the written weights as dense (V, J) float64)."""
    J = G_ref.shape[0]
    ibm = np.linalg.inv(C4 @ G_ref)
    ibm_acc = blob.add(np.swapaxes(ibm, 1, 2).astype(np.float32), _FLOAT, "MAT4")
    joints_idx, w = top_weights(template.weights, MAX_INFLUENCES)
    w32 = w.astype(np.float32)
    w32[:, 0] = np.float32(1.0) - w32[:, 1:].sum(axis=1, dtype=np.float32)
    dense = np.zeros((template.n_vertices, J))
    np.add.at(dense, (np.arange(template.n_vertices)[:, None], joints_idx), w32)
    rest_y = template.vertices @ C.T
    normals = _vertex_normals(rest_y, template.faces)
    attributes = pygltflib.Attributes(
        POSITION=blob.add(
            rest_y.astype(np.float32), _FLOAT, "VEC3", target=_ARRAY_BUFFER, bounds=True
        ),
        NORMAL=blob.add(normals, _FLOAT, "VEC3", target=_ARRAY_BUFFER),
        JOINTS_0=blob.add(joints_idx.astype(np.uint16), _USHORT, "VEC4", target=_ARRAY_BUFFER),
        WEIGHTS_0=blob.add(w32, _FLOAT, "VEC4", target=_ARRAY_BUFFER),
    )
    return ibm_acc, attributes, dense


def _write_morph_targets(
    blob: _Blob,
    pid: str,
    template: BodyTemplate,
    dense: np.ndarray,
    T: np.ndarray,
    surface: np.ndarray | None,
    F: int,
    C: np.ndarray,
) -> list[pygltflib.Attributes]:
    """One morph target per frame: POSITION deltas C @ (inv(A_v) s_f,v - v_ref) (inverse
    skinning, module docstring) with dense (V, J) weights as written and T (F, J, 4, 4).
    surface: (F, V, 3) metres, world frame; None: no targets (the skinned template)."""
    if surface is not None and np.shape(surface) != (F, template.n_vertices, 3):
        raise TracksError(
            f"surfaces[{pid!r}]: expected ({F}, {template.n_vertices}, 3), got {np.shape(surface)}"
        )
    targets = []
    if surface is not None:
        for f in range(F):
            d = _inverse_skinning_deltas(template, dense, T[f], np.asarray(surface[f], float))
            delta = (d @ C.T).astype(np.float32)
            acc = blob.add(delta, _FLOAT, "VEC3", target=_ARRAY_BUFFER, bounds=True)
            targets.append(pygltflib.Attributes(POSITION=acc))
    return targets


def _write_mesh(
    gltf: pygltflib.GLTF2,
    blob: _Blob,
    tracks: TracksDocument,
    pid: str,
    k: int,
    template: BodyTemplate,
    attributes: pygltflib.Attributes,
    targets: list[pygltflib.Attributes],
    ibm_acc: int,
    base: int,
) -> int:
    """The person's triangle indices, material (person_palette()[k + 1]), mesh (morph
    targets named ``frame_<index>``), skin over the joint nodes base.. base + J - 1, and the
    mesh node. Returns the mesh node's index."""
    sk = template.skeleton
    J = sk.n_joints
    indices = blob.add(
        template.faces.astype(np.uint32).reshape(-1, 1),
        _UINT,
        "SCALAR",
        target=_ELEMENT_ARRAY_BUFFER,
    )
    gltf.materials.append(
        pygltflib.Material(
            name=f"{pid}_material",
            pbrMetallicRoughness=pygltflib.PbrMetallicRoughness(
                baseColorFactor=_person_color(k),
                metallicFactor=METALLIC_FACTOR,
                roughnessFactor=ROUGHNESS_FACTOR,
            ),
        )
    )
    gltf.meshes.append(
        pygltflib.Mesh(
            name=pid,
            primitives=[
                pygltflib.Primitive(
                    attributes=attributes,
                    indices=indices,
                    material=len(gltf.materials) - 1,
                    targets=targets or None,
                )
            ],
            weights=[0.0] * len(targets) if targets else None,
            extras={"targetNames": [f"frame_{f.index:06d}" for f in tracks.frames]}
            if targets
            else {},
        )
    )
    gltf.skins.append(
        pygltflib.Skin(
            name=pid,
            joints=list(range(base, base + J)),
            skeleton=base + int(np.flatnonzero(sk.parents < 0)[0]),
            inverseBindMatrices=ibm_acc,
        )
    )
    mesh_node = len(gltf.nodes)
    gltf.nodes.append(
        pygltflib.Node(name=f"{pid}_mesh", mesh=len(gltf.meshes) - 1, skin=len(gltf.skins) - 1)
    )
    return mesh_node


def _vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(V, 3) float32 unit area-weighted normals (trimesh); isolated vertices get +y."""
    import trimesh

    n = np.array(
        trimesh.Trimesh(vertices=vertices, faces=faces, process=False).vertex_normals, np.float64
    )
    bad = np.linalg.norm(n, axis=1) < 0.5
    n[bad] = (0.0, 1.0, 0.0)
    return (n / np.linalg.norm(n, axis=1, keepdims=True)).astype(np.float32)


def write_result_glb(
    path: str | Path,
    tracks: TracksDocument,
    surfaces: dict[str, np.ndarray],
    templates: dict[str, BodyTemplate],
) -> Path:
    """Write :func:`result_gltf` as a .glb at ``path``; returns the path."""
    path = Path(path)
    path.write_bytes(b"".join(result_gltf(tracks, surfaces, templates).save_to_bytes()))
    return path


# --------------------------------------------------------------------------- reading back
def _accessor(gltf: pygltflib.GLTF2, blob: bytes, index: int) -> np.ndarray:
    """Float accessor ``index`` as (count, n) float64 (tightly packed views, as written here)."""
    acc = gltf.accessors[index]
    view = gltf.bufferViews[acc.bufferView]
    n = {"SCALAR": 1, "VEC3": 3, "VEC4": 4, "MAT4": 16}[acc.type]
    start = (view.byteOffset or 0) + (acc.byteOffset or 0)
    values = np.frombuffer(blob, dtype="<f4", count=acc.count * n, offset=start)
    return values.reshape(acc.count, n).astype(np.float64)


def read_joint_tracks(path: str | Path) -> dict[str, np.ndarray]:
    """{pid: (F, J, 3)} joint world positions (metres, the calibration's frame: C undone) at the
    animation's key frames of a result.glb (node globals composed from the animated TRS)."""
    gltf = pygltflib.GLTF2().load(str(path))
    blob = gltf.binary_blob()
    meta = gltf.asset.extras[EXTRAS_KEY]
    C = np.asarray(meta["to_y_up"], dtype=np.float64)
    anim = gltf.animations[0]
    sampled: dict[tuple[int, str], np.ndarray] = {}
    for ch in anim.channels:
        if ch.target.path not in ("translation", "rotation"):
            continue
        sampled[(ch.target.node, ch.target.path)] = _accessor(
            gltf, blob, anim.samplers[ch.sampler].output
        )
    parents = {c: i for i, n in enumerate(gltf.nodes) for c in n.children or []}
    out = {}
    for pid, person in meta["persons"].items():
        nodes = person["joint_nodes"]
        G: dict[int, np.ndarray] = {}
        for n in nodes:  # parents come first (skeleton order)
            t = sampled[(n, "translation")]
            R = Rotation.from_quat(sampled[(n, "rotation")]).as_matrix()
            local = rigid_transform(R, t)
            p = parents.get(n)
            G[n] = local if p is None else G[p] @ local
        positions = np.stack([G[n][:, :3, 3] for n in nodes], axis=1)  # (F, J, 3) y-up
        out[pid] = positions @ C  # C^T applied to row vectors: back to the world frame

    return out
