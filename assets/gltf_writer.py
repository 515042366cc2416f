"""A small glTF 2.0 (.glb) writer over pygltflib for the asset builder.

Geometry is given in lab coordinates (Z up, metres); the writer puts
everything under one root node that turns Z-up into glTF's Y-up, so any glTF
viewer shows the models upright and ``scene.gltf`` undoes it on load.
Textures are referenced by relative URI (the PNG files in ``assets/textures``)
rather than embedded, so each image is stored once in the repository.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pygltflib as g

#: glTF Y up ← lab Z up: rotate −90° about x (y_gltf = z_lab, z_gltf = −y_lab).
T_YUP_ZUP = np.array([[1.0, 0, 0, 0], [0, 0, 1, 0], [0, -1, 0, 0], [0, 0, 0, 1]])

_COMPONENT = {np.dtype("float32"): g.FLOAT, np.dtype("uint32"): g.UNSIGNED_INT, np.dtype("uint16"): g.UNSIGNED_SHORT,
              np.dtype("uint8"): g.UNSIGNED_BYTE}
_TYPE = {1: g.SCALAR, 2: g.VEC2, 3: g.VEC3, 4: g.VEC4, 16: g.MAT4}


class GltfWriter:
    """Accumulates meshes, materials, textures, nodes and skins; ``save`` writes one .glb."""

    def __init__(self, generator: str = "rehabvr assets/build_assets.py") -> None:
        self.doc = g.GLTF2(asset=g.Asset(generator=generator, version="2.0"))
        self.doc.samplers.append(g.Sampler(magFilter=g.LINEAR, minFilter=g.LINEAR_MIPMAP_LINEAR, wrapS=g.REPEAT, wrapT=g.REPEAT))
        self.blob = bytearray()
        self.roots: list[int] = []
        self._textures: dict[str, int] = {}

    def _view(self, data: bytes, target: int | None) -> int:
        while len(self.blob) % 4:
            self.blob.append(0)
        self.doc.bufferViews.append(g.BufferView(buffer=0, byteOffset=len(self.blob), byteLength=len(data), target=target))
        self.blob.extend(data)
        return len(self.doc.bufferViews) - 1

    def accessor(self, array: np.ndarray, target: int | None = g.ARRAY_BUFFER, bounds: bool = False) -> int:
        """Store an (N,) or (N, k) array; returns the accessor index."""
        a = np.ascontiguousarray(array)
        width = 1 if a.ndim == 1 else int(np.prod(a.shape[1:]))
        view = self._view(a.tobytes(), target)
        acc = g.Accessor(bufferView=view, componentType=_COMPONENT[a.dtype], count=len(a), type=_TYPE[width])
        if bounds:
            flat = a.reshape(len(a), -1)
            acc.min, acc.max = flat.min(axis=0).tolist(), flat.max(axis=0).tolist()
        self.doc.accessors.append(acc)
        return len(self.doc.accessors) - 1

    def texture(self, uri: str) -> int:
        """A texture reading the PNG at ``uri`` (relative to the .glb)."""
        if uri not in self._textures:
            self.doc.images.append(g.Image(uri=uri, mimeType="image/png"))
            self.doc.textures.append(g.Texture(source=len(self.doc.images) - 1, sampler=0))
            self._textures[uri] = len(self.doc.textures) - 1
        return self._textures[uri]

    def material(self, name: str, base_color=(1, 1, 1, 1), texture_uri: str | None = None, roughness: float = 0.7,
                 metallic: float = 0.0, double_sided: bool = False) -> int:
        pbr = g.PbrMetallicRoughness(baseColorFactor=list(map(float, base_color)), roughnessFactor=roughness, metallicFactor=metallic)
        if texture_uri:
            pbr.baseColorTexture = g.TextureInfo(index=self.texture(texture_uri))
        self.doc.materials.append(g.Material(name=name, pbrMetallicRoughness=pbr, doubleSided=double_sided,
                                             alphaMode=g.BLEND if base_color[3] < 1 else g.OPAQUE))
        return len(self.doc.materials) - 1

    def mesh(self, name: str, positions, normals, uvs, indices, material: int, joints=None, weights=None) -> int:
        """One primitive; uvs use the lab convention (v up) and are flipped to glTF's (v down)."""
        uv = np.asarray(uvs, dtype=np.float32).copy()
        uv[:, 1] = 1.0 - uv[:, 1]
        attrs = g.Attributes(POSITION=self.accessor(np.asarray(positions, np.float32), bounds=True),
                             NORMAL=self.accessor(np.asarray(normals, np.float32)),
                             TEXCOORD_0=self.accessor(uv))
        if joints is not None:
            attrs.JOINTS_0 = self.accessor(np.asarray(joints, np.uint16))
            attrs.WEIGHTS_0 = self.accessor(np.asarray(weights, np.float32))
        idx = self.accessor(np.asarray(indices, np.uint32).reshape(-1), target=g.ELEMENT_ARRAY_BUFFER)
        self.doc.meshes.append(g.Mesh(name=name, primitives=[g.Primitive(attributes=attrs, indices=idx, material=material)]))
        return len(self.doc.meshes) - 1

    def node(self, name: str, matrix: np.ndarray | None = None, translation=None, mesh: int | None = None,
             children: list[int] | None = None, skin: int | None = None, extras: dict | None = None) -> int:
        n = g.Node(name=name, mesh=mesh, children=children or [], skin=skin, extras=extras or {})
        if matrix is not None:
            n.matrix = np.asarray(matrix, dtype=np.float64).T.reshape(-1).tolist()  # glTF matrices are column-major
        elif translation is not None:
            n.translation = list(map(float, translation))
        self.doc.nodes.append(n)
        return len(self.doc.nodes) - 1

    def skin(self, name: str, joints: list[int], inverse_bind: np.ndarray, skeleton: int) -> int:
        ibm = np.ascontiguousarray(np.asarray(inverse_bind, dtype=np.float32).transpose(0, 2, 1)).reshape(len(joints), 16)
        self.doc.skins.append(g.Skin(name=name, joints=joints, inverseBindMatrices=self.accessor(ibm, target=None), skeleton=skeleton))
        return len(self.doc.skins) - 1

    def save(self, path: Path, top_level: list[int]) -> None:
        """Write the .glb with ``top_level`` nodes under the Z-up → Y-up root."""
        root = self.node("lab_to_gltf_axes", matrix=T_YUP_ZUP, children=top_level)
        self.doc.scenes = [g.Scene(name=Path(path).stem, nodes=[root])]
        self.doc.scene = 0
        self.doc.buffers = [g.Buffer(byteLength=len(self.blob))]
        self.doc.set_binary_blob(bytes(self.blob))
        self.doc.save_binary(str(path))
