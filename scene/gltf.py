"""Load glTF 2.0 files (.glb/.gltf, through pygltflib) into scene nodes, and the avatar's skin into a Rig.

Reads the subset the lab needs and most exporters write: node trees with
matrix or TRS transforms, indexed triangle primitives with POSITION, NORMAL,
TEXCOORD_0 and optionally JOINTS_0/WEIGHTS_0, metallic-roughness materials
with a base-colour texture (embedded or by relative URI), and skins with
inverse bind matrices.  glTF is Y up; the returned nodes are in the lab frame
(Z up, metres): the loader wraps the file's scene in ``T_zup_yup``.
Texture coordinates are flipped to the renderer's convention (v up).
"""

from __future__ import annotations

import io
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pygltflib as g
from PIL import Image

from scene.components import Material, Mesh, Skin
from scene.graph import Node
from scene.skinning import Rig
from tracking.errors import FormatError
from tracking.skeleton import JOINT_INDEX, N_JOINTS

#: lab Z up ← glTF Y up (rotate +90° about x).
T_ZUP_YUP = np.array([[1.0, 0, 0, 0], [0, 0, -1, 0], [0, 1, 0, 0], [0, 0, 0, 1]])

_DTYPE = {g.FLOAT: np.float32, g.UNSIGNED_INT: np.uint32, g.UNSIGNED_SHORT: np.uint16, g.UNSIGNED_BYTE: np.uint8,
          g.SHORT: np.int16, g.BYTE: np.int8}
_WIDTH = {g.SCALAR: 1, g.VEC2: 2, g.VEC3: 3, g.VEC4: 4, g.MAT4: 16}


@dataclass
class GltfAsset:
    """A loaded file: ``root`` node (lab frame) and, for skinned files, the rig of the first skin."""

    root: Node
    rig: Rig | None = None
    skinned_mesh: Mesh | None = None


class _Reader:
    def __init__(self, path: Path) -> None:
        self.path = path
        try:
            self.doc = g.GLTF2().load(str(path))
        except Exception as exc:  # pygltflib raises assorted errors on bad files
            raise FormatError(f"{path} is not a readable glTF file: {exc}") from None
        if self.doc is None:
            raise FormatError(f"{path} is not a readable glTF file")
        self.blob = self.doc.binary_blob()
        self._materials: dict[int, Material] = {}

    def buffer_bytes(self, index: int) -> bytes:
        buf = self.doc.buffers[index]
        if buf.uri is None:
            if self.blob is None:
                raise FormatError(f"{self.path}: buffer {index} has no data")
            return self.blob
        if buf.uri.startswith("data:"):
            return self.doc.decode_data_uri(buf.uri)
        return (self.path.parent / buf.uri).read_bytes()

    def view_bytes(self, index: int) -> tuple[bytes, int | None]:
        v = self.doc.bufferViews[index]
        data = self.buffer_bytes(v.buffer)
        start = v.byteOffset or 0
        return data[start:start + v.byteLength], v.byteStride

    def accessor(self, index: int) -> np.ndarray:
        a = self.doc.accessors[index]
        dtype = np.dtype(_DTYPE[a.componentType])
        width = _WIDTH[a.type]
        if a.bufferView is None:
            return np.zeros((a.count, width), dtype)
        data, stride = self.view_bytes(a.bufferView)
        offset = a.byteOffset or 0
        item = dtype.itemsize * width
        stride = stride or item
        if offset + stride * (a.count - 1) + item > len(data):
            raise FormatError(f"{self.path}: accessor {index} runs past its buffer view")
        raw = np.frombuffer(data, dtype=np.uint8, count=stride * (a.count - 1) + item, offset=offset)
        rows = np.lib.stride_tricks.as_strided(raw, shape=(a.count, item), strides=(stride, 1))
        out = np.ascontiguousarray(rows).view(dtype).reshape(a.count, width)
        if a.normalized and dtype.kind in "ui":
            out = out.astype(np.float32) / np.iinfo(dtype).max
        return out

    def image(self, index: int) -> np.ndarray:
        im = self.doc.images[index]
        if im.bufferView is not None:
            data = self.view_bytes(im.bufferView)[0]
        elif im.uri and im.uri.startswith("data:"):
            data = self.doc.decode_data_uri(im.uri)
        elif im.uri:
            p = self.path.parent / im.uri
            if not p.exists():
                raise FormatError(f"{self.path}: texture image {im.uri!r} not found")
            data = p.read_bytes()
        else:
            raise FormatError(f"{self.path}: image {index} has no data")
        with Image.open(io.BytesIO(data)) as img:
            return np.asarray(img.convert("RGBA" if img.mode in ("RGBA", "LA", "P") else "RGB"))

    def material(self, index: int | None) -> Material:
        if index is None:
            return Material()
        if index not in self._materials:
            m = self.doc.materials[index]
            pbr = m.pbrMetallicRoughness or g.PbrMetallicRoughness()
            tex = None
            if pbr.baseColorTexture is not None:
                tex = self.image(self.doc.textures[pbr.baseColorTexture.index].source)
            extensions = m.extensions or {}
            extras = m.extras or {}
            self._materials[index] = Material(
                name=m.name or f"material{index}", base_color=tuple(pbr.baseColorFactor or (1, 1, 1, 1)), texture=tex,
                roughness=1.0 if pbr.roughnessFactor is None else pbr.roughnessFactor,
                metalness=1.0 if pbr.metallicFactor is None else pbr.metallicFactor,
                emissive=tuple(m.emissiveFactor or (0, 0, 0)), double_sided=bool(m.doubleSided),
                unlit="KHR_materials_unlit" in extensions, casts_shadow=bool(extras.get("casts_shadow", True)))
        return self._materials[index]

    def meshes(self, index: int) -> list[Mesh]:
        out = []
        for k, prim in enumerate(self.doc.meshes[index].primitives):
            if prim.mode not in (None, g.TRIANGLES):
                continue
            at = prim.attributes
            pos = self.accessor(at.POSITION)
            nrm = self.accessor(at.NORMAL) if at.NORMAL is not None else None
            uv = self.accessor(at.TEXCOORD_0).astype(np.float32) if at.TEXCOORD_0 is not None else None
            if uv is not None:
                uv[:, 1] = 1.0 - uv[:, 1]
            idx = self.accessor(prim.indices).reshape(-1, 3) if prim.indices is not None else np.arange(len(pos)).reshape(-1, 3)
            joints = self.accessor(at.JOINTS_0) if at.JOINTS_0 is not None else None
            weights = self.accessor(at.WEIGHTS_0) if at.WEIGHTS_0 is not None else None
            name = self.doc.meshes[index].name or f"mesh{index}"
            out.append(Mesh(pos, idx, nrm, uv, self.material(prim.material), joints=joints, weights=weights,
                            name=f"{name}.{k}" if k else name))
        return out


def _local_matrix(n: g.Node) -> np.ndarray:
    if n.matrix is not None:
        return np.asarray(n.matrix, dtype=np.float64).reshape(4, 4).T
    m = np.eye(4)
    if n.scale is not None:
        m = np.diag([*n.scale, 1.0])
    if n.rotation is not None:
        x, y, z, w = n.rotation
        r = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                      [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                      [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
        m = np.vstack([np.hstack([r @ m[:3, :3], np.zeros((3, 1))]), [0, 0, 0, 1]])
    if n.translation is not None:
        m[:3, 3] = n.translation
    return m


def load_gltf(path: str | Path, prefix: str = "") -> GltfAsset:
    """Load a glTF file as a node tree in the lab frame; node names get ``prefix`` (keeps names unique)."""
    path = Path(path)
    if not path.exists():
        raise FormatError(f"model file {path} does not exist")
    r = _Reader(path)
    doc = r.doc
    scene_index = doc.scene or 0
    if not doc.scenes:
        raise FormatError(f"{path} has no scene")
    root = Node(f"{prefix}{path.stem}", T_ZUP_YUP)
    skinned: Mesh | None = None
    rig: Rig | None = None
    skin_joint_nodes: set[int] = set()
    for s in doc.skins:
        skin_joint_nodes.update(s.joints)

    def build(i: int, parent: Node) -> None:
        nonlocal skinned, rig
        n = doc.nodes[i]
        node = Node(f"{prefix}{n.name or f'node{i}'}", _local_matrix(n))
        parent.add(node)
        if n.mesh is not None:
            meshes = r.meshes(n.mesh)
            for k, mesh in enumerate(meshes):
                target = node if k == 0 else node.add(Node(f"{node.name}.{k}"))
                target.mesh = mesh
                if n.skin is not None and mesh.joints is not None:
                    rig, remap = _rig_from_skin(r, doc.skins[n.skin], path)
                    mesh.joints = remap[mesh.joints.astype(np.int64)].astype(np.float32)
                    mesh.skin = Skin(N_JOINTS)
                    skinned = mesh
        for c in n.children or []:
            build(c, node)

    for i in doc.scenes[scene_index].nodes:
        build(i, root)
    return GltfAsset(root, rig, skinned)


def _rig_from_skin(r: _Reader, skin: g.Skin, path: Path) -> tuple[Rig, np.ndarray]:
    """Rig (Kinect joint order) from a skin whose joint nodes are named after the Kinect v2 joints."""
    names = [r.doc.nodes[j].name for j in skin.joints]
    missing = sorted(set(JOINT_INDEX) - set(names))
    if missing:
        raise FormatError(f"{path}: avatar skin lacks Kinect joints {', '.join(missing[:4])}")
    ibm = r.accessor(skin.inverseBindMatrices).reshape(-1, 4, 4).transpose(0, 2, 1).astype(np.float64)
    rest = np.zeros((N_JOINTS, 3))
    remap = np.zeros(len(names), dtype=np.int64)
    for k, name in enumerate(names):
        j = JOINT_INDEX.get(name)
        if j is None:
            continue
        rest[j] = np.linalg.inv(ibm[k])[:3, 3]
        remap[k] = j
    return Rig(rest), remap
