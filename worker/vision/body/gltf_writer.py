"""Write a BodyTemplate as a rigged glTF 2.0 binary (.glb): the bundle's ``templates/<person>.glb``.

What is written (glTF 2.0 specification, "Skins", "Meshes", "Binary glTF"):

* one node per skeleton joint, in joint order, with the hierarchy of the skeleton and the local
  TRS of the reference pose (the joint frame of joint j is the rigid transform
  G_j = [O_j | q_j]; local = inv(G_parent) @ G_j, no scale);
* one skin whose inverse bind matrices are inv(G_j): the bind pose *is* the reference pose, and
  POSITION holds the reference-pose vertices, in the world frame as given (no z-up to y-up
  conversion here: the result exporter does that);
* one mesh node (not a joint, at the scene root) with one triangle primitive: POSITION (with
  min / max), NORMAL (area-weighted vertex normals, trimesh), JOINTS_0 (unsigned short) and
  WEIGHTS_0 (float) with the 4 largest weights of each vertex renormalised, ``_PART`` (unsigned
  short body-part id per vertex, an application-specific attribute), COLOR_0 when the template
  has colours and no ``color`` is given, and unsigned int indices;
* one material: baseColorFactor = ``color`` (or white, with vertex colours);
* extras under ``"troupe"``: the mesh's ``part_names``; per joint node its DoF ``axes``, joint
  ``limits`` (null for an infinite bound) and bone ``tip``, so that
  worker.vision.body.gltf_template.load_template reads back the same skeleton, parts, weights (top 4)
  and vertices.

The bytes are a function of the template only (no time stamps, fixed key order).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pygltflib
import trimesh
from scipy.spatial.transform import Rotation

from worker.vision.body.gltf_template import EXTRAS_KEY, PART_ATTRIBUTE
from worker.vision.body.skeleton import Skeleton
from worker.vision.body.template import BodyTemplate
from worker.vision.body.twists import rigid_transform

#: Skinning influences per vertex written (one JOINTS_0 / WEIGHTS_0 set).
MAX_INFLUENCES = 4
#: Generator string of the asset.
GENERATOR = "troupe gltf_writer"
#: Material defaults (dimensionless): a matte, non-metallic surface.
METALLIC_FACTOR = 0.0
ROUGHNESS_FACTOR = 0.9
#: Stride (bytes) of the unsigned short _PART attribute: vertex attributes must be 4-aligned.
PART_STRIDE_BYTES = 4

_FLOAT, _USHORT, _UINT = 5126, 5123, 5125
_ARRAY_BUFFER, _ELEMENT_ARRAY_BUFFER = 34962, 34963


class GltfWriteError(ValueError):
    """A template cannot be written as glTF (bad colour, too many joints or parts)."""


def top_weights(weights: np.ndarray, k: int = MAX_INFLUENCES) -> tuple[np.ndarray, np.ndarray]:
    """The k largest weights of each vertex, renormalised to sum 1.

    weights: (V, J) float64, non-negative. Returns joints (V, k) int64 and weights (V, k)
    float64, largest first (ties: lower joint index first); unused slots have joint 0, weight 0.
    """
    weights = np.asarray(weights, dtype=np.float64)
    V, J = weights.shape
    order = np.argsort(-weights, axis=1, kind="stable")[:, :k]
    w = np.take_along_axis(weights, order, axis=1)
    if order.shape[1] < k:  # fewer joints than slots
        pad = k - order.shape[1]
        order = np.pad(order, ((0, 0), (0, pad)))
        w = np.pad(w, ((0, 0), (0, pad)))
    w = np.where(w > 0.0, w, 0.0)
    sums = w.sum(axis=1, keepdims=True)
    if np.any(sums <= 0.0):
        raise GltfWriteError("a vertex has no positive skinning weight")
    w = w / sums
    order = np.where(w > 0.0, order, 0)
    return order.astype(np.int64), w


def _float32_weights(w: np.ndarray) -> np.ndarray:
    """float32 weights whose float32 sum is 1 (the largest absorbs the rounding)."""
    w32 = w.astype(np.float32)
    w32[:, 0] = np.float32(1.0) - w32[:, 1:].sum(axis=1, dtype=np.float32)
    return w32


def _vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(V, 3) float32 unit normals; vertices in no face get +z."""
    mesh = trimesh.Trimesh(vertices=vertices, faces=faces, process=False)
    n = np.array(mesh.vertex_normals, dtype=np.float64)
    length = np.linalg.norm(n, axis=1)
    n[length < 0.5] = (0.0, 0.0, 1.0)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    return n.astype(np.float32)


def _rigid_inverse(G: np.ndarray) -> np.ndarray:
    """Inverse of rigid transforms (J, 4, 4): [R^T | -R^T t] with an exact last row."""
    Rt = np.swapaxes(G[:, :3, :3], 1, 2)
    return rigid_transform(Rt, -np.einsum("jab,jb->ja", Rt, G[:, :3, 3]))


def _quaternion(R: np.ndarray) -> list[float]:
    """Unit quaternion (x, y, z, w) with w >= 0 of a rotation matrix."""
    q = Rotation.from_matrix(R).as_quat()
    if q[3] < 0:
        q = -q
    return [float(x) for x in q / np.linalg.norm(q)]


def _limit_list(limits: np.ndarray | None) -> list | None:
    if limits is None:
        return None
    return [[None if not np.isfinite(v) else float(v) for v in row] for row in np.asarray(limits)]


class _Blob:
    """Binary chunk under construction: buffer views and accessors appended in order."""

    def __init__(self, gltf: pygltflib.GLTF2):
        self.gltf = gltf
        self.data = bytearray()

    def add(
        self,
        array: np.ndarray,
        component: int,
        type_: str,
        *,
        target: int | None = None,
        stride: int | None = None,
        bounds: bool = False,
    ) -> int:
        """Append ``array`` (count, n) as a buffer view + accessor; returns the accessor index."""
        array = np.ascontiguousarray(array)
        count = array.shape[0]
        raw = array.tobytes()
        if stride is not None:  # pad every element to ``stride`` bytes
            element = array.itemsize * int(np.prod(array.shape[1:]))
            rows = np.frombuffer(raw, np.uint8).reshape(count, element)
            raw = np.pad(rows, ((0, 0), (0, stride - element))).tobytes()
        offset = len(self.data)
        self.data += raw
        self.data += b"\0" * (-len(self.data) % 4)
        self.gltf.bufferViews.append(
            pygltflib.BufferView(
                buffer=0, byteOffset=offset, byteLength=len(raw), byteStride=stride, target=target
            )
        )
        flat = array.reshape(count, -1)
        self.gltf.accessors.append(
            pygltflib.Accessor(
                bufferView=len(self.gltf.bufferViews) - 1,
                byteOffset=0,
                componentType=component,
                count=count,
                type=type_,
                min=[float(v) for v in flat.min(axis=0)] if bounds else [],
                max=[float(v) for v in flat.max(axis=0)] if bounds else [],
            )
        )
        return len(self.gltf.accessors) - 1


def _base_color(color) -> list[float]:
    if color is None:
        return [1.0, 1.0, 1.0, 1.0]
    c = [float(x) for x in np.asarray(color, dtype=np.float64).ravel()]
    if len(c) == 3:
        c.append(1.0)
    if len(c) != 4 or not all(0.0 <= x <= 1.0 for x in c):
        raise GltfWriteError(f"color: expected 3 or 4 values in [0, 1], got {color!r}")
    return c


def template_gltf(template: BodyTemplate, *, color=None) -> pygltflib.GLTF2:
    """The glTF document of ``template`` (see the module docstring), binary blob attached.

    color: RGB or RGBA in [0, 1] for baseColorFactor; None uses template.colors as COLOR_0
    (if any) on a white material.
    """
    sk = template.skeleton
    J = sk.n_joints
    if J > 65535 or len(template.part_names) > 65535:
        raise GltfWriteError("more than 65535 joints or parts do not fit unsigned short")
    base_color = _base_color(color)
    gltf = pygltflib.GLTF2(asset=pygltflib.Asset(version="2.0", generator=GENERATOR))
    blob = _Blob(gltf)

    G = rigid_transform(sk.orientations, sk.positions)  # (J, 4, 4) reference joint frames
    G_inv = _rigid_inverse(G)
    _write_joint_nodes(gltf, sk, G, G_inv)
    ibm = blob.add(np.swapaxes(G_inv, 1, 2).astype(np.float32), _FLOAT, "MAT4")  # column-major
    attributes = _write_vertex_attributes(blob, template, color)
    _write_mesh(gltf, blob, template, attributes, base_color)
    gltf.skins.append(pygltflib.Skin(name=template.name, joints=list(range(J)), skeleton=0))
    gltf.skins[0].inverseBindMatrices = ibm
    gltf.nodes.append(pygltflib.Node(name=template.name, mesh=0, skin=0))
    roots = [i for i, j in enumerate(sk.joints) if j.parent < 0]
    gltf.scenes.append(pygltflib.Scene(name=template.name, nodes=roots + [J]))
    gltf.scene = 0
    gltf.buffers.append(pygltflib.Buffer(byteLength=len(blob.data)))
    gltf.set_binary_blob(bytes(blob.data))
    return gltf


def _write_joint_nodes(
    gltf: pygltflib.GLTF2, sk: Skeleton, G: np.ndarray, G_inv: np.ndarray
) -> None:
    """One node per joint in skeleton order: the local transform of the reference pose
    (G: (J, 4, 4) joint frames, metres; G_inv their inverses) and the joint's DoF, axes,
    limits, tip and reference angles in the node's extras."""
    for i, joint in enumerate(sk.joints):
        local = G[i] if joint.parent < 0 else G_inv[joint.parent] @ G[i]
        extras = {
            "dof": joint.n_dof,
            "axes": np.asarray(joint.axes, dtype=np.float64).reshape(-1, 3).tolist(),
            "limits": _limit_list(joint.limits),
            "tip": None if joint.tip is None else [float(v) for v in joint.tip],
            "reference_angles": None
            if joint.reference_angles is None
            else [float(v) for v in joint.reference_angles],
        }
        gltf.nodes.append(
            pygltflib.Node(
                name=joint.name,
                children=list(map(int, sk.children[i])),
                translation=[float(v) for v in local[:3, 3]],
                rotation=_quaternion(local[:3, :3]),
                extras={EXTRAS_KEY: extras},
            )
        )


def _write_vertex_attributes(blob: _Blob, template: BodyTemplate, color) -> dict[str, int]:
    """POSITION (metres), NORMAL, JOINTS_0 / WEIGHTS_0 (the largest skinning weights),
    COLOR_0 (template.colors, when no material colour is given) and the body part of every
    vertex. Returns {attribute: accessor}."""
    V = template.n_vertices
    vertices = template.vertices.astype(np.float32)
    joints, weights = top_weights(template.weights)
    attributes = {
        "POSITION": blob.add(vertices, _FLOAT, "VEC3", target=_ARRAY_BUFFER, bounds=True),
        "NORMAL": blob.add(
            _vertex_normals(template.vertices, template.faces), _FLOAT, "VEC3", target=_ARRAY_BUFFER
        ),
        "JOINTS_0": blob.add(joints.astype(np.uint16), _USHORT, "VEC4", target=_ARRAY_BUFFER),
        "WEIGHTS_0": blob.add(_float32_weights(weights), _FLOAT, "VEC4", target=_ARRAY_BUFFER),
    }
    if color is None and template.colors is not None:
        colors = np.clip(np.asarray(template.colors, dtype=np.float64), 0.0, 1.0)
        attributes["COLOR_0"] = blob.add(
            colors.astype(np.float32), _FLOAT, "VEC3", target=_ARRAY_BUFFER
        )
    attributes[PART_ATTRIBUTE] = blob.add(
        template.vertex_parts.astype(np.uint16).reshape(V, 1),
        _USHORT,
        "SCALAR",
        target=_ARRAY_BUFFER,
        stride=PART_STRIDE_BYTES,
    )
    return attributes


def _write_mesh(
    gltf: pygltflib.GLTF2,
    blob: _Blob,
    template: BodyTemplate,
    attributes: dict[str, int],
    base_color: list[float],
) -> None:
    """The triangle indices, the material (baseColorFactor RGBA) and the mesh, with the
    template's part names in its extras."""
    indices = blob.add(
        template.faces.astype(np.uint32).reshape(-1, 1),
        _UINT,
        "SCALAR",
        target=_ELEMENT_ARRAY_BUFFER,
    )
    gltf.materials.append(
        pygltflib.Material(
            name=f"{template.name}_material",
            pbrMetallicRoughness=pygltflib.PbrMetallicRoughness(
                baseColorFactor=base_color,
                metallicFactor=METALLIC_FACTOR,
                roughnessFactor=ROUGHNESS_FACTOR,
            ),
        )
    )
    gltf.meshes.append(
        pygltflib.Mesh(
            name=template.name,
            primitives=[
                pygltflib.Primitive(
                    attributes=pygltflib.Attributes(**attributes),
                    indices=indices,
                    material=0,
                    mode=pygltflib.TRIANGLES,
                )
            ],
            extras={EXTRAS_KEY: {"part_names": list(template.part_names)}},
        )
    )


def template_glb_bytes(template: BodyTemplate, *, color=None) -> bytes:
    """The .glb file of ``template`` as bytes (deterministic)."""
    return b"".join(template_gltf(template, color=color).save_to_bytes())


def write_template_glb(template: BodyTemplate, path: str | Path, *, color=None) -> Path:
    """Write ``template`` as a rigged glTF 2.0 binary at ``path`` (see the module docstring).

    color: RGB or RGBA in [0, 1] for the material's baseColorFactor, or None to write
    template.colors as COLOR_0 (if any). Returns the path.
    """
    path = Path(path)
    path.write_bytes(template_glb_bytes(template, color=color))
    return path
