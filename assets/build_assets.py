"""Build every asset of the default scene: procedural textures (PNG) and the lab, crate and avatar (.glb).

Run from the repository root: ``.venv/bin/python assets/build_assets.py``.
Outputs (committed): ``assets/textures/*.png``, ``assets/models/{lab,crate,avatar}.glb``.
Everything is generated here from primitives and seeded noise (see LICENCES.md).
The avatar is a skinned mesh whose 25 joints are the Kinect v2 joints, named as
in ``tracking.skeleton``, in a T-pose rest with inverse bind matrices and
smooth ≤ 4-influence weights (``scene.skinning.skin_weights``).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
from PIL import Image

ROOT = Path(__file__).resolve().parent
sys.path.insert(0, str(ROOT.parent))

from assets import models, textures  # noqa: E402
from assets.gltf_writer import GltfWriter  # noqa: E402
from scene.skinning import Rig, skin_weights  # noqa: E402
from tracking.skeleton import JOINT_NAMES, N_JOINTS, PARENT, TREE_ORDER  # noqa: E402

TEXTURES = ROOT / "textures"
MODELS = ROOT / "models"
SEED = 2017

#: material name → (texture file or None, base colour RGBA linear, roughness, metallic, casts shadow)
LAB_MATERIALS = {
    "floor": ("floor_tiles.png", (1, 1, 1, 1), 0.55, 0.0, False),  # receives shadows, casts none
    "wall": ("wall_paint.png", (1, 1, 1, 1), 0.9, 0.0, False),
    "ceiling": ("wall_paint.png", (0.95, 0.95, 0.95, 1), 0.95, 0.0, False),
    "wood": ("wood.png", (1, 1, 1, 1), 0.5, 0.0, True),
    "metal": ("brushed_metal.png", (1, 1, 1, 1), 0.35, 0.8, True),
    "glass": (None, (0.62, 0.78, 0.90, 0.35), 0.1, 0.0, False),
    "dark": (None, (0.05, 0.05, 0.06, 1), 0.4, 0.1, True),
    "panel": (None, (1.0, 1.0, 0.98, 1), 1.0, 0.0, False),
}
CRATE_MATERIALS = {
    "crate": ("crate_plastic.png", (1, 1, 1, 1), 0.45, 0.0, True),
    "crate_rim": (None, (0.09, 0.25, 0.62, 1), 0.45, 0.0, True),
    "handle": (None, (0.15, 0.15, 0.16, 1), 0.3, 0.6, True),
}


def write_textures(rng: np.random.Generator) -> None:
    TEXTURES.mkdir(exist_ok=True)
    images = {
        "wood.png": textures.wood(rng),
        "floor_tiles.png": textures.floor_tiles(rng),
        "crate_plastic.png": textures.crate_plastic(rng),
        "wall_paint.png": textures.wall_paint(rng),
        "brushed_metal.png": textures.brushed_metal(rng),
    }
    # the avatar's atlas: shirt, trousers, skin, shoes quadrants (see models.ATLAS; v up, so skin/shoes are the bottom row)
    q = 128
    atlas = np.zeros((2 * q, 2 * q, 3), np.uint8)
    atlas[:q, :q] = textures.fabric(rng, q, color=(0.16, 0.42, 0.46))       # top-left: shirt
    atlas[:q, q:] = textures.fabric(rng, q, color=(0.12, 0.14, 0.26))       # top-right: trousers
    atlas[q:, :q] = textures.skin(rng, q)                                    # bottom-left: skin
    atlas[q:, q:] = textures.fabric(rng, q, color=(0.10, 0.09, 0.08))       # bottom-right: shoes
    images["avatar_atlas.png"] = atlas
    for name, img in images.items():
        Image.fromarray(img).save(TEXTURES / name, optimize=True)


def write_grouped(path: Path, groups: dict, materials: dict, name: str) -> None:
    w = GltfWriter()
    nodes = []
    for mat_name, geo in groups.items():
        tex, color, rough, metal, shadow = materials[mat_name]
        m = w.material(mat_name, color, f"../textures/{tex}" if tex else None, rough, metal, double_sided=mat_name == "glass")
        w.doc.materials[m].extras = {"casts_shadow": shadow}
        if mat_name == "panel":
            w.doc.materials[m].emissiveFactor = [0.6, 0.6, 0.58]
        if mat_name == "ceiling":  # lit from below by the room, which one sun cannot do
            w.doc.materials[m].emissiveFactor = [0.25, 0.25, 0.25]
        mesh = w.mesh(f"{name}_{mat_name}", geo.positions, geo.normals, geo.uvs, geo.indices, m)
        nodes.append(w.node(f"{name}_{mat_name}", mesh=mesh))
    w.save(path, [w.node(name, children=nodes)])


def write_avatar(path: Path) -> None:
    rest, geo, owner = models.build_avatar()
    rig = Rig(rest)
    joints, weights = skin_weights(geo.positions, owner, rig)
    w = GltfWriter()
    joint_nodes = [0] * N_JOINTS
    for j in reversed(TREE_ORDER):  # children first, so parents can list them
        kids = [joint_nodes[c] for c in TREE_ORDER if PARENT[c] == j]
        local = rest[j] - (rest[PARENT[j]] if PARENT[j] >= 0 else 0)
        joint_nodes[j] = w.node(JOINT_NAMES[j], translation=local, children=kids)
    mat = w.material("avatar", (1, 1, 1, 1), "../textures/avatar_atlas.png", 0.8, 0.0)
    mesh = w.mesh("avatar", geo.positions, geo.normals, geo.uvs, geo.indices, mat, joints=joints, weights=weights)
    ibm = np.tile(np.eye(4), (N_JOINTS, 1, 1))
    ibm[:, :3, 3] = -rest  # the rest joint frames are translations only
    skin = w.skin("kinect_v2", joint_nodes, ibm, skeleton=joint_nodes[TREE_ORDER[0]])
    body = w.node("avatar_mesh", mesh=mesh, skin=skin)
    w.save(path, [joint_nodes[TREE_ORDER[0]], body])


def main() -> int:
    rng = np.random.default_rng(SEED)
    MODELS.mkdir(exist_ok=True)
    write_textures(rng)
    write_grouped(MODELS / "lab.glb", models.build_lab(), LAB_MATERIALS, "lab")
    write_grouped(MODELS / "crate.glb", models.build_crate(), CRATE_MATERIALS, "crate")
    write_avatar(MODELS / "avatar.glb")
    total = sum(p.stat().st_size for p in [*TEXTURES.glob("*.png"), *MODELS.glob("*.glb")])
    print(f"assets written: {total / 1e6:.2f} MB in {TEXTURES.relative_to(ROOT.parent)} and {MODELS.relative_to(ROOT.parent)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
