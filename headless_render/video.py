"""Where rendered frames go: one PNG, a folder of numbered PNGs, or an H.264 MP4 (imageio-ffmpeg).

``FrameSink(output, fps)`` decides by the path: ``*.mp4`` → video, ``*.png``
→ a single image (the first frame written), anything else → a folder that
receives ``frame_00000.png`` … .  Frames are (H, W, 3) uint8, row 0 at the top.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image

from tracking.errors import FormatError


class FrameSink:
    """Context manager collecting frames; ``paths`` lists what was written."""

    def __init__(self, output: str | Path, fps: float = 30.0) -> None:
        self.output = Path(output)
        self.fps = fps
        self.paths: list[Path] = []
        self._writer = None
        self._count = 0
        suffix = self.output.suffix.lower()
        self.kind = "mp4" if suffix == ".mp4" else "png" if suffix == ".png" else "dir"
        if self.kind == "dir":
            self.output.mkdir(parents=True, exist_ok=True)
        else:
            if not self.output.parent.exists():
                raise FormatError(f"folder {self.output.parent} does not exist")

    def write(self, frame: np.ndarray) -> None:
        img = np.ascontiguousarray(frame, dtype=np.uint8)
        if self.kind == "png":
            if self._count == 0:
                Image.fromarray(img).save(self.output, optimize=True)
                self.paths.append(self.output)
        elif self.kind == "dir":
            p = self.output / f"frame_{self._count:05d}.png"
            Image.fromarray(img).save(p)
            self.paths.append(p)
        else:
            if self._writer is None:
                import imageio.v2 as imageio

                if img.shape[0] % 2 or img.shape[1] % 2:
                    raise FormatError(f"MP4 frames need even sizes, got {img.shape[1]}x{img.shape[0]}")
                self._writer = imageio.get_writer(str(self.output), fps=self.fps, codec="libx264", quality=7,
                                                  pixelformat="yuv420p", macro_block_size=1)
                self.paths.append(self.output)
            self._writer.append_data(img)
        self._count += 1

    def close(self) -> None:
        if self._writer is not None:
            self._writer.close()
            self._writer = None

    def __enter__(self) -> FrameSink:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
