"""TEMPORARY stand-in for scene.render until the renderer lands: flat-coloured lines and boxes.

World W, Z up, metres.  Draws a floor grid, the sensors, the crate as a box and
skeletons as line segments, into whatever framebuffer is bound.  No lens
distortion: the headset frame is the two eye views side by side.
"""

from __future__ import annotations

import numpy as np

from tracking.skeleton import BONES

_VS = """
#version 330
uniform mat4 mvp;
in vec3 in_pos;
in vec3 in_col;
out vec3 col;
void main() { gl_Position = mvp * vec4(in_pos, 1.0); col = in_col; }
"""
_FS = """
#version 330
in vec3 col;
out vec4 frag;
void main() { frag = vec4(col, 1.0); }
"""

_BOX_EDGES = [(0, 1), (1, 3), (3, 2), (2, 0), (4, 5), (5, 7), (7, 6), (6, 4), (0, 4), (1, 5), (2, 6), (3, 7)]


def _grid_lines() -> np.ndarray:
    lines = []
    for v in np.arange(-2.0, 2.01, 0.5):
        lines += [[v, -2, 0], [v, 2, 0], [-2, v, 0], [2, v, 0]]
    return np.array(lines, dtype=np.float64)


class StandinRenderer:
    """A minimal moderngl renderer (per-context program and buffers)."""

    def __init__(self, ctx) -> None:
        self.ctx = ctx
        self.prog = ctx.program(vertex_shader=_VS, fragment_shader=_FS)
        self.vbo = ctx.buffer(reserve=4 * 6 * 4096, dynamic=True)
        self.vao = ctx.vertex_array(self.prog, [(self.vbo, "3f 3f", "in_pos", "in_col")])
        self._grid = _grid_lines()

    def _lines(self, points: np.ndarray, colour) -> np.ndarray:
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        col = np.broadcast_to(np.asarray(colour, dtype=np.float64), pts.shape)
        return np.concatenate([pts, col], axis=1)

    def _skeleton(self, joints: np.ndarray, colour) -> np.ndarray:
        segs = np.array([[joints[p], joints[c]] for p, c in BONES]).reshape(-1, 3)
        ok = np.isfinite(segs).all(axis=1).reshape(-1, 2).all(axis=1).repeat(2)
        return self._lines(segs[ok], colour)

    def draw(self, view: np.ndarray, proj: np.ndarray, state: dict, viewport: tuple[int, int, int, int]) -> None:
        """Draw ``state`` (keys: skeleton, raw, crate_pose, sensors) with the given camera into ``viewport``."""
        parts = [self._lines(self._grid, (0.45, 0.45, 0.5))]
        if state.get("skeleton") is not None:
            parts.append(self._skeleton(state["skeleton"], (0.95, 0.75, 0.3)))
        for joints, colour in state.get("raw", []):
            parts.append(self._skeleton(joints, colour))
        pose = state.get("crate_pose")
        if pose is not None:
            half = np.array([0.2, 0.15, 0.14])
            corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * half
            world = corners @ pose[:3, :3].T + pose[:3, 3]
            colour = (0.9, 0.2, 0.2) if state.get("crate_stale") else (0.2, 0.6, 1.0)
            parts.append(self._lines(np.array([[world[a], world[b]] for a, b in _BOX_EDGES]).reshape(-1, 3), colour))
        for pos in state.get("sensors", []):
            parts.append(self._lines(np.array([pos, pos - [0, 0, pos[2]]]), (0.3, 0.9, 0.4)))
        data = np.concatenate(parts).astype("f4")[: 4096]
        self.vbo.orphan()
        self.vbo.write(data.tobytes())
        self.ctx.viewport = viewport
        self.prog["mvp"].write((proj @ view).T.astype("f4").tobytes())
        self.vao.render(mode=self.ctx.LINES, vertices=len(data))

    def release(self) -> None:
        for obj in (self.vao, self.vbo, self.prog):
            obj.release()
