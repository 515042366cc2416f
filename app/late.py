"""Work that may be late and must never stall a frame: video encoding, reports, calibration steps.

``LateWork`` is one background thread taking jobs in order; ``VideoSink``
takes RGB frames from the loop into a bounded queue and encodes them to MP4
(imageio-ffmpeg, H.264) on its own thread — when the encoder falls behind,
frames are dropped and counted rather than the loop waiting.
"""

from __future__ import annotations

import concurrent.futures
import logging
import queue
import threading
from pathlib import Path
from typing import Any
from collections.abc import Callable

import numpy as np

log = logging.getLogger(__name__)


class LateWork:
    """A single worker thread for slow jobs; ``submit`` returns a Future at once."""

    def __init__(self) -> None:
        self._pool = concurrent.futures.ThreadPoolExecutor(max_workers=1, thread_name_prefix="rehabvr-late")

    def submit(self, fn: Callable[..., Any], *args: Any, **kwargs: Any) -> concurrent.futures.Future:
        return self._pool.submit(fn, *args, **kwargs)

    def close(self, wait: bool = True) -> None:
        self._pool.shutdown(wait=wait)


class VideoSink:
    """An MP4 file fed with (H, W, 3) uint8 frames from the loop, encoded on a background thread.

    path : Path — output .mp4 (must not exist)
    fps : frame rate of the file, Hz
    """

    def __init__(self, path: str | Path, fps: float, max_queue: int = 32) -> None:
        self.path = Path(path)
        self.fps = float(fps)
        self.frames_written = 0
        self.frames_dropped = 0
        self.error: str | None = None
        self._queue: queue.Queue = queue.Queue(maxsize=max_queue)
        self._thread = threading.Thread(target=self._run, name=f"video-{self.path.name}", daemon=True)
        self._thread.start()

    def push(self, frame: np.ndarray, copies: int = 1) -> None:
        """Queue ``frame`` ``copies`` times (repeats keep the file's clock real when the loop is slower)."""
        for _ in range(max(1, copies)):
            try:
                self._queue.put_nowait(frame)
            except queue.Full:
                self.frames_dropped += 1

    def _run(self) -> None:
        import imageio.v2 as imageio

        writer = None
        try:
            while True:
                frame = self._queue.get()
                if frame is None:
                    break
                if writer is None:
                    writer = imageio.get_writer(str(self.path), fps=self.fps, codec="libx264", quality=6,
                                                macro_block_size=2, ffmpeg_log_level="error")
                writer.append_data(frame)
                self.frames_written += 1
        except Exception as exc:  # a broken encoder loses the video, never the session
            self.error = f"{type(exc).__name__}: {exc}"
            log.error("video %s failed: %s", self.path, self.error)
        finally:
            if writer is not None:
                writer.close()

    def close(self, timeout: float = 60.0) -> None:
        """Finish encoding what is queued and close the file."""
        self._queue.put(None)
        self._thread.join(timeout)
