"""Headset rendering speed: our moderngl renderer vs pyrender's OffscreenRenderer on the same scene.

Scene: the full lab + the crate + the skinned avatar (posed from the simulated
"lifting" exercise), seen from the patient's eyes at 2 × 960 × 1080.  Ours:
shadow map, 4× MSAA, both eyes, then the DK2 lens-distortion pass into the
1920 × 1080 panel, offscreen via EGL.  pyrender (in a subprocess, with
PYOPENGL_PLATFORM=egl): the same meshes and textures, both eyes at 960 × 1080
with its directional shadows and MSAA; it has no skinning (the avatar is
skinned on the CPU and re-uploaded each frame) and no lens pass.

Printed: frame time (wall, including glFinish) for both, their ratio, and the
CPU time per frame spent in Python (scene update + skinning matrices + draw
submission, measured with a 16 × 16 target so rasterisation does not count).
The submission is measured twice: on llvmpipe, subtracting the time spent inside
Mesa's draw/clear/blit calls, and in a child process on Mesa's no-op driver
(``GALLIUM_NOOP=1``, with ``GALLIUM_THREAD=0`` so Mesa's GL front end runs in
the calling thread and is counted, not in a helper thread), where every GL call
returns at once, so what is left is Python, moderngl and Mesa's front end —
what a GPU machine pays.  The GL calls per frame (draws, buffer writes, uniform writes,
texture binds) are counted there too.

    .venv/bin/python benchmarks/render_speed.py [--quick] [--frames N]

Absolute times on llvmpipe (software rasterisation) say little about a GPU;
the ratio and the Python CPU time are what carry over.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

EYE = (960, 1080)


def _poses(frames: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Skeletons, crate poses and head poses of the lifting exercise, ``frames`` samples from the reach/carry part."""
    from headless_render.simsession import crate_pose
    from scene.stereo import head_pose_from_skeleton
    from tracking.sim.motion import make_motion

    m = make_motion("lifting", rate=30.0)
    idx = np.linspace(int(8 * 30), int(14 * 30), frames).astype(int)
    crate = [crate_pose(m.extras["crate"][i], float(m.extras["crate_yaw"][i])) for i in idx]
    heads = [head_pose_from_skeleton(m.positions[i]) for i in idx]
    return m.positions[idx], np.stack(crate), np.stack(heads)


def bench_ours(frames: int) -> dict:
    from headless_render.context import OffscreenContext
    from scene.lab import build_default_scene
    from scene.render import Renderer, StereoRenderer
    from scene.settings import RenderSettings

    skel, crate, heads = _poses(frames)
    lab = build_default_scene()
    lab.headset_mode()
    with OffscreenContext("egl") as oc:
        ctx = oc.ctx
        renderer = Renderer(ctx, RenderSettings())
        stereo = StereoRenderer(renderer, eye_size=EYE)
        panel = oc.target(2 * EYE[0], EYE[1])
        # warm-up: shader compilation and first uploads
        for k in range(2):
            lab.set_skeleton(skel[k])
            stereo.render_headset(lab.scene, heads[k], panel.fbo)
        ctx.finish()
        wall = []
        for k in range(frames):
            t0 = time.perf_counter()
            lab.set_skeleton(skel[k])
            lab.set_effector_pose(crate[k])
            stereo.render_headset(lab.scene, heads[k], panel.fbo)
            ctx.finish()
            wall.append(time.perf_counter() - t0)
        # Python CPU per frame: same work into tiny targets (no MSAA), so rasterisation is negligible
        cpu = _cpu_frames(oc, lab, renderer.resources, skel, crate, heads)
        draws = renderer.last_draw_count
        info = oc.renderer_name
    return {"frame_ms": 1e3 * float(np.median(wall)), **cpu, "draws_per_eye": draws, "gl": info}


def _cpu_frames(oc, lab, resources, skel, crate, heads, count: bool = False) -> dict:
    """Python CPU per frame: the same work into tiny targets (no MSAA), so rasterisation is negligible (ms medians);
    with ``count``, also the GL calls per frame (``calls``)."""
    from scene.render import Renderer, StereoRenderer
    from scene.settings import RenderSettings

    ctx = oc.ctx
    tiny_renderer = Renderer(ctx, RenderSettings(msaa=0, shadow_map_size=16), resources=resources)
    tiny = StereoRenderer(tiny_renderer, eye_size=(16, 16))
    tiny_panel = oc.target(32, 16)
    tiny.render_headset(lab.scene, heads[0], tiny_panel.fbo)
    ctx.finish()
    update, submit, driver = [], [], []
    with _DriverTimer() as timer, _CallCounter(enabled=count) as counter:
        for k in range(len(skel)):
            t0 = time.thread_time()
            lab.set_skeleton(skel[k])
            lab.set_effector_pose(crate[k])
            t1 = time.thread_time()
            timer.total = 0.0
            tiny.render_headset(lab.scene, heads[k], tiny_panel.fbo)
            t2 = time.thread_time()
            ctx.finish()
            update.append(t1 - t0)
            submit.append(t2 - t1 - timer.total)
            driver.append(timer.total)
    return {"update_ms": 1e3 * float(np.median(update)), "submit_ms": 1e3 * float(np.median(submit)),
            "driver_ms": 1e3 * float(np.median(driver)), "calls_ms": 1e3 * float(np.median(np.add(submit, driver))),
            "calls": {k: v / len(skel) for k, v in counter.counts.items()}}


def bench_noop(frames: int) -> dict:
    """Runs in a subprocess on Mesa's no-op driver: CPU per frame with every GL call returning at once, and GL calls per frame."""
    from headless_render.context import OffscreenContext
    from scene.lab import build_default_scene

    skel, crate, heads = _poses(frames)
    lab = build_default_scene()
    lab.headset_mode()
    with OffscreenContext("egl") as oc:
        cpu = _cpu_frames(oc, lab, None, skel, crate, heads)
        cpu["calls"] = _cpu_frames(oc, lab, None, skel, crate, heads, count=True)["calls"]  # counting slows the calls: apart
        return {**cpu, "gl": oc.renderer_name}


class _CallCounter:
    """Benchmark-only: counts moderngl calls by kind (draws, buffer writes, uniform writes, texture binds, state changes)."""

    NAMES = (("draws", "VertexArray", "render"), ("buffer writes", "Buffer", "write"), ("uniform writes", "Uniform", "write"),
             ("texture binds", "Texture", "use"), ("uniform-block binds", "Buffer", "bind_to_uniform_block"),
             ("enable/disable", "Context", "enable"), ("enable/disable", "Context", "disable"))

    def __init__(self, enabled: bool = True) -> None:
        self.enabled = enabled
        self.counts: dict[str, int] = {}
        self._saved: list = []

    def __enter__(self):
        import moderngl

        if not self.enabled:
            return self
        for key, cls_name, meth in self.NAMES:
            cls = getattr(moderngl, cls_name)
            orig = getattr(cls, meth)
            self._saved.append((cls, meth, orig))
            self.counts.setdefault(key, 0)

            def wrapped(*a, __orig=orig, __key=key, **kw):
                self.counts[__key] += 1
                return __orig(*a, **kw)
            setattr(cls, meth, wrapped)
        # Uniform.value is a property: count its setter too
        cls = moderngl.Uniform
        prop = cls.value
        self._saved.append((cls, "value", prop))

        def setter(uniform, value, __prop=prop):
            self.counts["uniform writes"] += 1
            __prop.fset(uniform, value)
        cls.value = property(prop.fget, setter)
        return self

    def __exit__(self, *exc):
        for cls, meth, orig in reversed(self._saved):
            setattr(cls, meth, orig)


class _DriverTimer:
    """Benchmark-only: accumulates the calling thread's CPU time spent inside the GL calls where Mesa does its work
    (draws, clears, blits), so the Python share of the frame can be reported apart from the driver's."""

    NAMES = (("VertexArray", "render"), ("Framebuffer", "clear"), ("Context", "copy_framebuffer"))

    def __enter__(self):
        import moderngl

        self.total = 0.0
        self._saved = []
        for cls_name, meth in self.NAMES:
            cls = getattr(moderngl, cls_name)
            orig = getattr(cls, meth)
            self._saved.append((cls, meth, orig))

            def wrapped(*a, __orig=orig, **kw):
                t = time.thread_time()
                try:
                    return __orig(*a, **kw)
                finally:
                    self.total += time.thread_time() - t
            setattr(cls, meth, wrapped)
        return self

    def __exit__(self, *exc):
        for cls, meth, orig in self._saved:
            setattr(cls, meth, orig)


def bench_pyrender(frames: int) -> dict:
    """Runs in a subprocess (PYOPENGL_PLATFORM=egl set before PyOpenGL loads)."""
    import pyrender
    import trimesh
    from PIL import Image

    from scene.lab import build_default_scene
    from scene.skinning import skin_vertices
    from scene.stereo import HeadsetOptics, eye_poses

    skel, crate, heads = _poses(frames)
    lab = build_default_scene()
    lab.headset_mode()
    scene = pyrender.Scene(ambient_light=lab.scene.ambient, bg_color=[*lab.scene.background, 1.0])

    def material(m):
        tex = None
        if m.texture is not None:
            tex = pyrender.Texture(source=Image.fromarray(m.texture), source_channels="RGB" if m.texture.shape[2] == 3 else "RGBA")
        return pyrender.MetallicRoughnessMaterial(baseColorFactor=list(m.base_color), baseColorTexture=tex,
                                                  metallicFactor=m.metalness, roughnessFactor=m.roughness,
                                                  alphaMode="BLEND" if m.base_color[3] < 1 else "OPAQUE", doubleSided=m.double_sided)

    def pmesh(mesh, positions=None):
        uv = mesh.uvs
        tm = trimesh.Trimesh(positions if positions is not None else mesh.positions, mesh.indices, vertex_normals=mesh.normals, process=False)
        tm.visual = trimesh.visual.TextureVisuals(uv=uv)
        return pyrender.Mesh.from_trimesh(tm, material=material(mesh.material), smooth=True)

    effector_node = None
    for node in lab.scene.mesh_nodes():
        if node.mesh.skinned or node.mesh.instances is not None:
            continue
        pn = scene.add(pmesh(node.mesh), pose=node.world_pose)
        if node.name.startswith("effector/"):
            effector_node = (pn, np.linalg.inv(lab.effector.world_pose) @ node.world_pose)
    light = lab.scene.lights()[0]
    scene.add(pyrender.DirectionalLight(color=light.light.color, intensity=3.0 * light.light.intensity), pose=light.world_pose)
    o = HeadsetOptics()
    cams = []
    for eye in (0, 1):
        left, right, down, up = o.fov_tangents(eye)
        yfov = 2 * np.arctan(max(up, -down))
        cams.append(scene.add(pyrender.PerspectiveCamera(yfov=yfov, aspectRatio=EYE[0] / EYE[1], znear=0.05, zfar=50.0)))
    avatar = lab.avatar
    avatar_node = None
    r = pyrender.OffscreenRenderer(*EYE)
    flags = pyrender.RenderFlags.SHADOWS_DIRECTIONAL

    def frame(k):
        nonlocal avatar_node
        pose = avatar.update(skel[k])
        verts = skin_vertices(pose.matrices, avatar.mesh.positions, avatar.mesh.joints, avatar.mesh.weights)
        if avatar_node is not None:
            scene.remove_node(avatar_node)
        avatar_node = scene.add(pmesh(avatar.mesh, verts.astype(np.float32)))
        if effector_node is not None:
            scene.set_pose(effector_node[0], crate[k] @ effector_node[1])
        for eye, pose_e in enumerate(eye_poses(heads[k], o.ipd)):
            scene.set_pose(cams[eye], pose_e)
            scene.main_camera_node = cams[eye]
            r.render(scene, flags=flags)

    frame(0)
    frame(1)
    wall = []
    for k in range(frames):
        t0 = time.perf_counter()
        frame(k)
        wall.append(time.perf_counter() - t0)
    r.delete()
    return {"frame_ms": 1e3 * float(np.median(wall))}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="one round of 8 frames instead of two rounds of 30")
    ap.add_argument("--frames", type=int, default=None)
    ap.add_argument("--ours-only", action="store_true", help="skip the pyrender comparison")
    ap.add_argument("--pyrender-worker", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--noop-worker", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    frames = args.frames or (8 if args.quick else 30)
    if args.pyrender_worker:
        print(json.dumps(bench_pyrender(frames)))
        return 0
    if args.noop_worker:
        print(json.dumps(bench_noop(max(frames, 30))))
        return 0
    rounds = 1 if args.quick else 2
    env = dict(os.environ, PYOPENGL_PLATFORM="egl")
    ours_runs, theirs_runs, failure = [], [], None
    # alternate the two renderers so a change of machine load (2 shared cores) hits both alike
    for _ in range(rounds):
        ours_runs.append(bench_ours(frames))
        if args.ours_only or failure:
            continue
        proc = subprocess.run([sys.executable, __file__, "--pyrender-worker", "--frames", str(frames)], env=env,
                              capture_output=True, text=True, timeout=1800)
        if proc.returncode == 0 and proc.stdout.strip():
            theirs_runs.append(json.loads(proc.stdout.strip().splitlines()[-1]))
        else:
            failure = " | ".join((proc.stderr or proc.stdout).strip().splitlines()[-3:])
    ours = {k: float(np.median([r[k] for r in ours_runs])) if isinstance(ours_runs[0][k], float) else ours_runs[0][k] for k in ours_runs[0]}
    print(f"GL: {ours['gl']}; {rounds} × {frames} frames of lab + crate + skinned avatar, 2 × {EYE[0]} × {EYE[1]} + lens pass")
    print(f"ours     : {ours['frame_ms']:8.1f} ms/frame (shadows, MSAA 4×, both eyes, distortion into 1920×1080)"
          f"  rounds: {_join([r['frame_ms'] for r in ours_runs], '.0f')}")
    if theirs_runs:
        theirs = float(np.median([r["frame_ms"] for r in theirs_runs]))
        print(f"pyrender : {theirs:8.1f} ms/frame (directional shadows, MSAA, both eyes, CPU skinning, no lens pass)"
              f"  rounds: {_join([r['frame_ms'] for r in theirs_runs], '.0f')}")
        ratios = [o["frame_ms"] / t["frame_ms"] for o, t in zip(ours_runs, theirs_runs)]
        print(f"ratio    : {ours['frame_ms'] / theirs:8.2f} (ours / pyrender; target ≤ 0.5)  per round: {_join(ratios, '.2f')}")
    elif failure:
        print("pyrender : could not run — " + failure)
    _print_python(ours)
    noop_env = dict(os.environ, GALLIUM_NOOP="1", GALLIUM_THREAD="0")
    proc = subprocess.run([sys.executable, __file__, "--noop-worker", "--frames", str(frames)], env=noop_env,
                          capture_output=True, text=True, timeout=600)
    if proc.returncode == 0 and proc.stdout.strip():
        noop = json.loads(proc.stdout.strip().splitlines()[-1])
        print(f"no-op GL: {noop['update_ms'] + noop['calls_ms']:8.2f} ms/frame CPU = scene update + skinning {noop['update_ms']:.2f} + "
              f"draw submission {noop['calls_ms']:.2f} with every GL call returning at once ({noop['gl']}, GALLIUM_NOOP=1 GALLIUM_THREAD=0)")
        print("GL calls : " + ", ".join(f"{k} {v:.0f}" for k, v in noop["calls"].items()) + " per headset frame")
    else:
        print("no-op GL: could not run — " + " | ".join((proc.stderr or proc.stdout).strip().splitlines()[-3:]))
    return 0


def _join(values, fmt: str) -> str:
    return ", ".join(format(v, fmt) for v in values)


def _print_python(ours: dict) -> None:
    total = ours["update_ms"] + ours["submit_ms"]
    print(f"python   : {total:8.2f} ms/frame CPU = scene update + skinning {ours['update_ms']:.2f} + draw submission {ours['submit_ms']:.2f} "
          f"({ours['draws_per_eye']} draws per eye + shadow pass + lens pass; target ≤ 2 ms)")
    print(f"driver   : {ours['driver_ms']:8.2f} ms/frame CPU inside Mesa's draw/clear/blit calls on the calling thread (llvmpipe; a GPU driver queues these)")


if __name__ == "__main__":
    raise SystemExit(main())
