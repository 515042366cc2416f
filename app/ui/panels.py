"""The operator window's ImGui panels, drawn from ``OperatorModel`` (they only read it and call its actions).

Layout over the third-person 3-D view: a red banner across the top while
anything is degraded; on the left the session panel (exercise and its
instructions, subject ID, recording, markers, haptics, raw skeletons) and the
calibration steps; on the right the sensor table and the frame timing; along
the bottom the live leg and back angle plots (ImPlot).
"""

from __future__ import annotations

import math
from typing import Any

from imgui_bundle import imgui, implot

from app.loop import STAGES
from app.ui.plots import PlotWindow
from app.ui.model import CALIBRATION_LABELS, CALIBRATION_STEPS, ROBOT_SAFE_STATE

RED = imgui.ImVec4(0.75, 0.1, 0.1, 0.92)
GREEN = imgui.ImVec4(0.4, 0.9, 0.4, 1.0)
AMBER = imgui.ImVec4(1.0, 0.75, 0.2, 1.0)
GREY = imgui.ImVec4(0.7, 0.7, 0.7, 1.0)
LEFT_W, RIGHT_W = 340.0, 430.0
PLOT_H = 190.0


def _fmt(value: float, spec: str = ".1f") -> str:
    return "-" if value is None or not math.isfinite(value) else format(value, spec)


def _track(rects: dict | None, key: str) -> None:
    """Remember where the last item was drawn (ImGui units), so tests can click it through ImGui's own input."""
    if rects is not None:
        lo, hi = imgui.get_item_rect_min(), imgui.get_item_rect_max()
        rects[key] = (lo.x, lo.y, hi.x, hi.y)


_LAYOUT = {"key": None}
#: Texts formatted once per change of what they show (``_timing_lines``, ``_row_cells``).
_TEXT: dict[str, Any] = {"summary": None, "timing": [], "rows": {}, "reports": {}}


def _place(x: float, y: float, w: float, h: float) -> None:
    """Initial panel geometry; re-applied when the window size or the banner height changes (else the operator's)."""
    cond = imgui.Cond_.always if _LAYOUT.get("relayout") else imgui.Cond_.first_use_ever
    imgui.set_next_window_pos(imgui.ImVec2(x, y), cond)
    imgui.set_next_window_size(imgui.ImVec2(w, h), cond)


def draw_banner(model: Any, width: float) -> float:
    """The degraded-state banner; returns its height (0 when all is well)."""
    if not model.banner:
        return 0.0
    height = 14.0 + 18.0 * len(model.banner)
    imgui.set_next_window_pos(imgui.ImVec2(0, 0))
    imgui.set_next_window_size(imgui.ImVec2(width, height))
    imgui.push_style_color(imgui.Col_.window_bg, RED)
    flags = (imgui.WindowFlags_.no_title_bar | imgui.WindowFlags_.no_resize | imgui.WindowFlags_.no_move
             | imgui.WindowFlags_.no_saved_settings | imgui.WindowFlags_.no_focus_on_appearing | imgui.WindowFlags_.no_nav)
    imgui.begin("##degraded", None, flags)
    for message in model.banner:
        imgui.text(f"DEGRADED  {message}")
    imgui.end()
    imgui.pop_style_color()
    return height


def draw_session(model: Any, top: float, height: float, rects: dict | None = None) -> None:
    _place(8, top, LEFT_W, height)
    imgui.begin("Session")
    current = model.exercises.index(model.exercise) if model.exercise in model.exercises else 0
    changed, index = imgui.combo("exercise", current, list(model.exercises))
    _track(rects, "exercise")
    if changed:
        model.select_exercise(model.exercises[index])
    imgui.text_wrapped(model.instructions)
    imgui.separator()
    changed, text = imgui.input_text("subject ID", model.subject)
    if changed:
        model.subject = text.strip()
    if model.recording:
        clicked = imgui.button("Stop recording")
        _track(rects, "stop_recording")
        if clicked:
            model.stop_recording()
        imgui.same_line()
        imgui.text_colored(RED, "REC")
        imgui.text_wrapped(str(model.recording_path.name if model.recording_path else ""))
    else:
        clicked = imgui.button("Start recording")
        _track(rects, "start_recording")
        if clicked:
            try:
                model.start_recording(model.subject)
            except Exception as exc:  # an invalid subject ID is shown, not raised
                model.notices.append(str(exc))
    changed, text = imgui.input_text("##marker", model.marker_text)
    if changed:
        model.marker_text = text
    imgui.same_line()
    clicked = imgui.button("Add marker")
    _track(rects, "add_marker")
    if clicked:
        model.add_marker()
    imgui.separator()
    imgui.text("Haptics (sent to the robot)")
    changed_m, mass = imgui.slider_float("weight kg", model.mass, 0.0, 20.0, "%.1f")
    _track(rects, "weight")
    changed_f, friction = imgui.slider_float("friction N.s/m", model.friction, 0.0, 20.0, "%.1f")
    _track(rects, "friction")
    if changed_m or changed_f:
        model.set_haptics(mass, friction)
    if any(line.startswith(("robot link was lost", ROBOT_SAFE_STATE)) for line in model.banner):
        clicked = imgui.button("Re-arm robot")
        _track(rects, "rearm_robot")
        if clicked:
            model.rearm_robot()
    _, model.show_raw = imgui.checkbox("show each sensor's raw skeleton", model.show_raw)
    for note in model.notices[-3:]:
        imgui.text_colored(AMBER, note)
    imgui.end()


def draw_calibration(model: Any, top: float, height: float, rects: dict | None = None, x: float = 8.0) -> None:
    _place(x, top, RIGHT_W, height)
    imgui.begin("Calibration")
    for step in CALIBRATION_STEPS:
        clicked = imgui.button(CALIBRATION_LABELS[step])
        _track(rects, f"calibration_{step}")
        if clicked:
            model.run_calibration_step(step)
        _report(model.calibration_results.get(step))
    for sensor in model.drift.alarmed():   # a sensor the drift monitor believes moved: re-calibrate it, or dismiss
        clicked = imgui.button(f"Re-calibrate {sensor} from the skeleton")
        _track(rects, f"recalibrate_{sensor}")
        if clicked:
            model.recalibrate_from_skeleton(sensor)
        imgui.same_line()
        clicked = imgui.button(f"Dismiss##{sensor}")
        _track(rects, f"dismiss_{sensor}")
        if clicked:
            model.dismiss_drift(sensor)
    _report(model.calibration_results.get("skeleton"), "skeleton: ")
    _draw_walk_calibration(model, rects)
    imgui.end()


def _draw_walk_calibration(model: Any, rects: dict | None) -> None:
    """`calibrate skeleton --all` on the session's last closed recording: Accept / Refuse when it passed, and its table."""
    walk = model.walk
    if walk.running:
        imgui.text_colored(GREY, f"placing every sensor from {walk.recording.name}…")
    else:
        clicked = imgui.button("Every sensor from the recorded walk (skeleton --all)")
        _track(rects, "calibration_skeleton_all")
        if clicked:
            model.calibrate_all_from_walk()
    if walk.pending is not None:   # above its table, which is long (three lines a sensor): no scrolling to answer
        clicked = imgui.button("Accept the new calibration")
        _track(rects, "accept_skeleton_all")
        if clicked:
            model.answer_walk_calibration(True)
        imgui.same_line()
        clicked = imgui.button("Refuse##skeleton_all")
        _track(rects, "refuse_skeleton_all")
        if clicked:
            model.answer_walk_calibration(False)
    _report(model.calibration_results.get("skeleton_all"), "every sensor: ")


def _report(report: Any, prefix: str = "") -> None:
    """A step's StepReport under its button: pass/fail and its summary, then one line per check."""
    if report is None:
        return
    imgui.push_text_wrap_pos(0.0)
    imgui.text_colored(GREEN if report.passed else AMBER, prefix + ("pass  " if report.passed else "fail  ") + report.summary)
    for line in report_lines(report):
        imgui.text_colored(GREY, line)
    imgui.pop_text_wrap_pos()


def report_lines(report: Any) -> list[str]:
    """The checks of a StepReport as the panel prints them: "label  value unit  (≤ limit)  PASS|FAIL", then its notes
    (formatted once per report: a report is never changed, a new run is a new report)."""
    cached = _TEXT["reports"].get(report.step)
    if cached is not None and cached[0] is report:
        return cached[1]
    lines = []
    for c in report.checks:
        limit = "" if c.limit is None else f"  (≤ {c.limit:.3g})"
        verdict = {None: "", True: "  PASS", False: "  FAIL"}[c.passed]
        lines.append(f"  {c.label}  {_fmt(c.value, '.3g')} {c.unit}{limit}{verdict}".rstrip())
    lines += [f"  {note}" for note in report.notes]
    _TEXT["reports"][report.step] = (report, lines)
    return lines


def draw_sensors(model: Any, x: float, top: float, height: float) -> None:
    _place(x, top, RIGHT_W, height)
    imgui.begin("Sensors")
    flags = imgui.TableFlags_.borders | imgui.TableFlags_.row_bg | imgui.TableFlags_.sizing_fixed_fit
    if imgui.begin_table("sensors", 8, flags):
        for title in ("sensor", "Hz", "lat ms", "offset ms", "joints", "quality", "mirror", "state"):
            imgui.table_setup_column(title)
        imgui.table_headers_row()
        for row in model.sensors.values():
            imgui.table_next_row()
            colour, cells = _row_cells(row)
            for i, cell in enumerate(cells):
                imgui.table_set_column_index(i)
                if i == 0:
                    imgui.text_colored(colour, cell)
                else:
                    imgui.text(cell)
            imgui.table_set_column_index(7)
            imgui.text_colored(GREEN if row.connected and not row.degraded else AMBER, "ok" if row.connected and not row.degraded else "!")
        imgui.end_table()
    for row in model.sensors.values():
        for reason in row.degraded:
            imgui.text_colored(AMBER, f"{row.name}: {reason}")
    unmatched = getattr(model, "unmatched_streams", [])
    if unmatched:   # MoCap streams that feed no calibrated sensor: not sensors, but their data is in the recording
        imgui.separator()
        imgui.text_colored(AMBER, f"Unmatched streams ({len(unmatched)}), recorded but not fused:")
        for line in unmatched:
            imgui.text_colored(AMBER, f"  {line}")
    imgui.end()


def draw_timing(model: Any, x: float, top: float, height: float) -> None:
    _place(x, top, RIGHT_W, height)
    imgui.begin("Frame timing")
    for line in _timing_lines(model.frame_summary):
        imgui.text(line)
    imgui.end()


def _timing_lines(s: dict) -> list[str]:
    """The frame-timing panel's lines for one statistics summary (the model replaces the dict at each update, twice a
    second, so the lines are formatted once per summary, not on every operator frame)."""
    if _TEXT.get("summary") is s:
        return _TEXT["timing"]
    lines = []
    if s:
        lines.append(f"frames {s['frames']}   missed {s['missed']}   within budget {_fmt(100 * s['within_budget'], '.0f')} %"
                     f"   stalls > 1 s: {s.get('stalls', 0)}")
        lines.append(f"CPU per frame: median {_fmt(s['cpu']['median'], '.2f')} ms, p95 {_fmt(s['cpu']['p95'], '.2f')} ms")
        lines.append(f"capture-to-display latency: median {_fmt(s['latency']['median'])} ms")
        for stage in STAGES:
            v = s["stages"][stage]
            lines.append(f"  {stage:<10} {_fmt(v['median'], '.2f'):>6} ms  (p95 {_fmt(v['p95'], '.2f')})")
    _TEXT["summary"], _TEXT["timing"] = s, lines
    return lines


def _row_cells(row: Any) -> tuple[Any, tuple[str, ...]]:
    """(name colour, the row's cell texts) of one sensor row, formatted again only when its values changed (they
    change with the sensor statistics, ten times a second)."""
    key = (row.name, row.rate, row.latency_ms, row.clock_offset_ms, row.tracked_joints, row.quality, row.mirror_events, tuple(row.colour))
    cached = _TEXT["rows"].get(row.name)
    if cached is not None and cached[0] == key:
        return cached[1]
    cells = (row.name, _fmt(row.rate), _fmt(row.latency_ms), _fmt(row.clock_offset_ms, ".2f"), str(row.tracked_joints),
             _fmt(row.quality, ".2f"), str(row.mirror_events))
    entry = (imgui.ImVec4(*row.colour, 1.0), cells)
    if len(_TEXT["rows"]) > 64:  # sensors come and go by name; keep the cache small
        _TEXT["rows"].clear()
    _TEXT["rows"][row.name] = (key, entry)
    return entry


def draw_plots(model: Any, width: float, height: float, window: PlotWindow | None = None) -> None:
    """The leg and back angle plots; ``window`` keeps numpy copies of the model's deques between frames (None: copied whole)."""
    _place(LEFT_W + 16, height - PLOT_H - 8, max(200.0, width - LEFT_W - RIGHT_W - 32), PLOT_H)
    imgui.begin("Leg and back angles")
    t, series = (window or PlotWindow()).sync(model.plot_time, model.plots)
    if implot.begin_plot("##angles", imgui.ImVec2(-1, -1)):
        implot.setup_axes("time (s)", "angle (deg)")
        implot.setup_axes_limits(-model.plot_seconds, 0.0, -5.0, 120.0, imgui.Cond_.always)
        if t.size:
            x = t - t[-1]
            for key, label in (("knee_left", "left knee"), ("knee_right", "right knee"), ("back", "back")):
                implot.plot_line(label, x, series[key])
        implot.end_plot()
    imgui.end()


def draw_operator_ui(model: Any, size: tuple[int, int], rects: dict | None = None, plots: PlotWindow | None = None) -> None:
    """Every panel, for an operator window of ``size`` (w, h) pixels; call between new_frame and render.

    plots : the overlay's PlotWindow (the angle samples copied once each instead of every frame)

    Left column: the session panel; right column: sensors, frame timing, calibration; bottom centre: angle plots.
    """
    w, h = float(size[0]), float(size[1])
    top = draw_banner(model, w) + 8.0
    key = (w, h, top)
    _LAYOUT["relayout"] = _LAYOUT["key"] != key
    _LAYOUT["key"] = key
    avail = h - top - 8.0
    draw_session(model, top, avail, rects)
    x = w - RIGHT_W - 8
    gap = 8.0
    sensors_h, timing_h = max(150.0, 0.34 * avail), max(140.0, 0.30 * avail)
    draw_sensors(model, x, top, sensors_h - gap)
    draw_timing(model, x, top + sensors_h, timing_h - gap)
    draw_calibration(model, top + sensors_h + timing_h, max(120.0, avail - sensors_h - timing_h), rects, x=x)
    draw_plots(model, w, h, plots)
