"""Run a short windowed session over fake devices and print what happened as JSON (run by test_windows in its own process).

Its own process because GLX (the windows) and EGL (the offscreen tests' context) must not meet in one process.
"""

from __future__ import annotations

import json
import sys
import threading
import time
from pathlib import Path


def main(out_dir: str) -> int:
    import glfw
    import pyxdf

    from app.config import parse_config
    from app.session import SessionFolder
    from app.session_run import SessionRunner
    from app.windows import WindowSystem
    from tests.app.fakes import fake_rig

    config = parse_config({"app": {"headset_size": [480, 270], "operator_size": [960, 540], "fullscreen_headset": False},
                           "render": {"msaa": 0, "shadow_map_size": 512, "eye_width": 240, "eye_height": 270}})
    rig = fake_rig()
    runner = SessionRunner(config, rig, SessionFolder.create(Path(out_dir), "w1"), record=True, subject="w1")
    seen: dict = {}

    def close_when_running() -> None:
        end = time.monotonic() + 60
        while time.monotonic() < end:
            views, loop = getattr(runner, "views", None), runner.loop
            if views is not None and loop is not None and loop.stats.frames >= 5:
                seen["frames_before_close"] = loop.stats.frames
                seen["ui_frames"] = views.windows.ui.frames
                seen["windows"] = [glfw.get_window_attrib(w, glfw.VISIBLE) for w in (views.windows.headset, views.windows.operator)]
                # the operator view samples the headset's shadow map instead of drawing its own
                seen["shadow_passes"] = [views.headset_views.renderer.shadow_passes, views.operator_views.renderer.shadow_passes]
                seen["operator_shadowed"] = views.operator_views.renderer.last_shadowed
                glfw.set_window_should_close(views.windows.operator, True)  # the operator clicks the close box
                return
            time.sleep(0.05)

    closer = threading.Thread(target=close_when_running, daemon=True)
    closer.start()
    summary = runner.run(None, headless=False)
    closer.join(5)
    streams, _ = pyxdf.load_xdf(str(runner.model.recordings[0]))
    markers = [m[0] for s in streams if s["info"]["name"][0] == "rehabvr-markers" for m in s["time_series"]]
    seen.update(frames=summary["frames"], quit=runner.model.quit_requested, robot_safe=rig.robot.safe,
                recording=runner.model.recording, last_marker=markers[-1], glfw_owners=WindowSystem._instances)
    print(json.dumps(seen))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1]))
