"""The default virtual environment: the lab, the robot's effector as a milk crate, the avatar, skeleton overlays.

``build_default_scene()`` reads ``assets/scenes/lab.toml`` (or any scene
description file) and returns a ``LabScene``: the ``Scene`` plus handles the
main loop updates each frame — ``set_effector_pose`` (the crate, exactly
where the robot's handles are; thesis §2.4.3), ``set_skeleton`` (the avatar
and the fused-skeleton overlay; §2.4.4), ``set_raw_skeletons`` (one colour per
sensor, operator view) and the operator camera.  Lab world W, Z up, metres.
The room's furniture (the 75 cm tables and the 1.30 m shelf of the lifting
tasks) is part of ``lab.glb``, built by ``assets/build_assets.py`` from
``tracking.lab``, the one description of the lab the simulator and the robot
also use; the crate's frame is its handle midpoint, handles along its y axis.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from scene.avatar import Avatar
from scene.camera import look_at
from scene.components import Camera, Light
from scene.description import DEFAULT_SCENE_FILE, SceneDescription, load_description
from scene.gltf import load_gltf
from scene.graph import Node, Scene
from scene.components import Material
from scene.overlay import FUSED_COLOR, SENSOR_COLORS, SkeletonBatch, SkeletonOverlay, segment_matrices
from scene.primitives import cylinder, to_mesh
from tracking.errors import FormatError


def _yaw_pose(position, yaw_deg: float) -> np.ndarray:
    c, s = np.cos(np.radians(yaw_deg)), np.sin(np.radians(yaw_deg))
    p = np.eye(4)
    p[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    p[:3, 3] = position
    return p


def _light_pose(direction) -> np.ndarray:
    """Pose whose −z axis is the light's travel direction."""
    d = np.asarray(direction, dtype=np.float64)
    return look_at(-d, (0.0, 0.0, 0.0), (0.0, 1.0, 0.0) if abs(d[2]) > 0.99 * np.linalg.norm(d) else (0.0, 0.0, 1.0))


class LabScene:
    """A built environment and the handles the main loop updates.

    scene : Scene
    avatar : Avatar or None
    effector : Node or None — the crate (its pose is ``T_world_effector``)
    fused_overlay : SkeletonOverlay — the fused skeleton as bones and joints (hidden in the headset)
    cameras : dict[str, Node] — cameras of the description (``"operator"``)
    """

    def __init__(self, description: SceneDescription) -> None:
        self.description = description
        self.scene = Scene(description.name, ambient=description.ambient, background=description.background)
        for light in description.lights:
            self.scene.add(Node(light.name, _light_pose(light.direction),
                                light=Light(light.color, light.intensity, True, light.shadow_extent)))
        for m in description.models:
            asset = load_gltf(m.file, prefix=f"{m.name}/")
            holder = Node(m.name, _yaw_pose(m.position, m.yaw_deg))
            holder.add(asset.root)
            self.scene.add(holder)
        self.effector: Node | None = None
        if description.effector is not None:
            e = description.effector
            self.effector = Node("effector", _yaw_pose(e.position, e.yaw_deg))
            self.effector.add(load_gltf(e.file, prefix="effector/").root)
            self.scene.add(self.effector)
        self.cables: Node | None = None
        if description.cables is not None and self.effector is not None:
            c = description.cables
            self._winches = np.asarray(c.winches, dtype=np.float64)
            self._anchors = np.asarray(description.effector.anchors, dtype=np.float64)
            self._cable_radius = c.radius
            self.cables = self.scene.add(Node("cables", mesh=to_mesh(cylinder(1.0, 1.0, 8, caps=False),
                                                                     Material("cable", (*c.color, 1.0), roughness=0.5))))
            self._update_cables()
        self.avatar: Avatar | None = None
        if description.avatar is not None:
            asset = load_gltf(description.avatar, prefix="avatar/")
            if asset.rig is None or asset.skinned_mesh is None:
                raise FormatError(f"{description.avatar} has no skinned mesh with Kinect v2 joints")
            node = next(n for n in asset.root.walk() if n.mesh is asset.skinned_mesh)
            node.parent.remove(node)
            node.set_pose(np.eye(4))  # skinning matrices place the mesh in world
            holder = self.scene.add(Node("avatar"))
            holder.add(node)
            self.avatar = Avatar(asset.rig, asset.skinned_mesh, holder)
            self.avatar.reset()
        self.fused_overlay = SkeletonOverlay("fused_skeleton", FUSED_COLOR).attach(self.scene)
        self.fused_overlay.group.visible = False
        self._fused: tuple | None = None
        self._fused_stale = False  # the overlay has not been brought up to ``_fused`` yet
        #: every sensor's raw skeleton, one colour each, all in two draw calls (operator view)
        self.raw_overlay = SkeletonBatch("raw_skeletons").attach(self.scene)
        self.raw_overlay.group.visible = False
        self._raw_colors: dict[str, tuple] = {}
        self.cameras: dict[str, Node] = {}
        for c in description.cameras:
            node = Node(f"camera/{c.name}", look_at(c.position, c.target), camera=Camera(yfov=np.radians(c.fov_deg)))
            self.scene.add(node)
            self.cameras[c.name] = node
        if "operator" not in self.cameras:
            self.cameras["operator"] = self.scene.add(Node("camera/operator", look_at((2.6, -2.9, 2.1), (0, 0.2, 0.9)), camera=Camera()))

    # -- per-frame updates --------------------------------------------------------------------------------
    def set_effector_pose(self, T_world_effector: np.ndarray | None) -> None:
        """Place the crate (4, 4 ``T_world_effector``, metres); None hides it (robot link lost)."""
        if self.effector is None:
            return
        if T_world_effector is None:
            self.effector.visible = False
            if self.cables is not None:
                self.cables.visible = False
            return
        if self.cables is not None:
            self.cables.visible = True
        self.effector.visible = True
        if np.array_equal(T_world_effector, self.effector.pose):
            return  # the crate rests (or the robot sent no new state): its nodes keep their boxes, blocks and cables
        self.effector.set_pose(T_world_effector)
        self._update_cables()

    def _update_cables(self) -> None:
        """Cables from each winch to its anchor on the effector (instanced thin cylinders)."""
        if self.cables is None:
            return
        T = self.effector.world_pose
        ends = self._anchors @ T[:3, :3].T + T[:3, 3]
        seg = ends - self._winches
        self.cables.mesh.set_instances(segment_matrices(self._winches, seg, np.linalg.norm(seg, axis=1), self._cable_radius))

    def set_skeleton(self, positions: np.ndarray | None, valid: np.ndarray | None = None, coasting: np.ndarray | None = None) -> None:
        """Pose the avatar and the fused overlay from (25, 3) fused joints, world m (None hides both)."""
        if positions is None:
            if self.avatar is not None:
                self.avatar.node.visible = False
            self.set_overlay_skeleton(None)
            return
        if self.avatar is not None:
            self.avatar.node.visible = True
            self.avatar.update(positions, valid, coasting)
        self.set_overlay_skeleton(positions, valid)

    def set_overlay_skeleton(self, positions: np.ndarray | None, valid: np.ndarray | None = None) -> None:
        """The fused skeleton drawn as bones and joints in the operator view, (25, 3) world m (None or NaN rows hide).

        A hidden overlay (headset view, or operator frames skipped by ``[app] operator_every``) is brought up to
        date only when ``operator_mode`` shows it, so frames that do not draw it do not pay for it.
        """
        self._fused = None if positions is None else (positions, valid)
        self._fused_stale = True
        if self.fused_overlay.group.visible:
            self._refresh_overlay()

    def _refresh_overlay(self) -> None:
        if self._fused_stale:
            self.fused_overlay.update(*(self._fused or (np.full((25, 3), np.nan),)))
            self._fused_stale = False

    def set_fused(self, fused: Any) -> None:
        """Same as ``set_skeleton`` from a ``FusedSkeleton`` (or None)."""
        if fused is None:
            self.set_skeleton(None)
        else:
            self.set_skeleton(fused.positions, None, getattr(fused, "coasting", None))

    def set_raw_skeletons(self, skeletons: dict[str, np.ndarray]) -> None:
        """Per-sensor raw skeletons in world (name → (25, 3) m), each in its own colour; absent names hide."""
        for name, pos in skeletons.items():
            if name not in self._raw_colors:
                self._raw_colors[name] = SENSOR_COLORS[len(self._raw_colors) % len(SENSOR_COLORS)]
            self.raw_overlay.set(name, pos, self._raw_colors[name])
        for name in self.raw_overlay.names:
            if name not in skeletons:
                self.raw_overlay.remove(name)

    def raw_color(self, name: str) -> tuple:
        """RGBA of sensor ``name``'s raw skeleton (the fused skeleton's colour for an unknown name)."""
        return self._raw_colors.get(name, FUSED_COLOR)

    # -- view modes ---------------------------------------------------------------------------------------
    def operator_mode(self, skeleton: bool = True, raw: bool = True) -> None:
        """Show overlays for the operator (the fused skeleton, raw skeletons)."""
        if skeleton:
            self._refresh_overlay()
        self.fused_overlay.group.visible = skeleton and self.fused_overlay.joints.mesh.instances is not None and len(self.fused_overlay.joints.mesh.instances) > 0
        if raw:
            self.raw_overlay.refresh()
        self.raw_overlay.group.visible = raw and not self.raw_overlay.empty

    def hide_overlays(self) -> None:
        """Hide the operator's overlays; while hidden, a new skeleton is only recorded, and ``operator_mode`` brings them up to date."""
        self.fused_overlay.group.visible = False
        self.raw_overlay.group.visible = False

    def headset_mode(self, avatar: bool = True) -> None:
        """Hide the overlays: the patient sees the lab, the crate and their avatar."""
        self.hide_overlays()
        if self.avatar is not None:
            self.avatar.node.visible = avatar


def build_default_scene(path: str | Path | None = None) -> LabScene:
    """The lab of ``assets/scenes/lab.toml`` (or the scene description file at ``path``)."""
    return LabScene(load_description(DEFAULT_SCENE_FILE if path in (None, "default") else path))
