"""``[app]`` section of rehabvr.toml: the main loop, the windows, the operator UI and the demo."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class AppSettings:
    """The main loop, its windows, the operator UI and the embedded demo."""

    #: Demo length when run headless, seconds.
    demo_duration: float = 30.0
    #: Frame rate of the main loop when no headset sets it, Hz.
    loop_hz: float = 75.0
    #: Exercise the demo's simulated patient performs (one of the thesis's ten; see `rehabvr demo --help`).
    demo_exercise: str = "lifting"
    #: Folder under which `rehabvr demo` writes its session folders.
    demo_output: str = "sessions"
    #: Headset panel size when no headset monitor is found (a DK2 panel is 1920 x 1080), pixels.
    headset_size: tuple[int, int] = (1920, 1080)
    #: Operator window size, pixels.
    operator_size: tuple[int, int] = (1280, 720)
    #: Offscreen (headless) headset frame size; smaller than the panel so llvmpipe keeps up, pixels.
    headless_headset_size: tuple[int, int] = (960, 540)
    #: Offscreen (headless) operator view size, pixels.
    headless_operator_size: tuple[int, int] = (960, 540)
    #: Frame rate of the MP4 files written by a headless session, Hz.
    video_fps: float = 25.0
    #: Open the headset window fullscreen on the headset's monitor when one is found.
    fullscreen_headset: bool = True
    #: A headset monitor reported in portrait (DK2 not rotated by the OS) gets the frame turned counter-clockwise (else clockwise).
    portrait_counter_clockwise: bool = False
    #: Draw the operator view every Nth frame (the patient's headset view is drawn every frame); 2 halves its cost.
    operator_every: int = 2
    #: Seconds of history shown by the live angle plots.
    plot_seconds: float = 20.0
    #: Show every sensor's raw skeleton (each in its own colour) in the operator's 3-D view at start-up.
    show_raw_skeletons: bool = False
    #: Head pose older than this (no fused head joint), seconds, is reported degraded.
    head_stale_after: float = 0.5
