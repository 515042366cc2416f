"""Work that may be late and must never stall a frame: video encoding.

``VideoSink`` takes RGB frames from the loop into a bounded queue and encodes them to MP4
(imageio-ffmpeg, H.264) on its own thread — when the encoder falls behind,
frames are dropped and counted rather than the loop waiting.
"""

from __future__ import annotations

import logging
import queue
import threading
from pathlib import Path

import numpy as np

log = logging.getLogger(__name__)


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
        try:
            self._queue.put_nowait((frame, max(1, int(copies))))
        except queue.Full:
            self.frames_dropped += max(1, int(copies))

    def _run(self) -> None:
        import imageio.v2 as imageio

        writer = None
        try:
            while True:
                item = self._queue.get()
                if item is None:
                    break
                frame, copies = item
                if writer is None:
                    writer = imageio.get_writer(str(self.path), fps=self.fps, codec="libx264", quality=6,
                                                macro_block_size=2, ffmpeg_log_level="error")
                for _ in range(copies):
                    writer.append_data(frame)
                self.frames_written += copies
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
