"""rehabvr study: study.toml, session discovery, the cache, failure isolation, Ctrl-C, LocalCluster = in-process, the report."""

from __future__ import annotations

import dataclasses
import math
import shutil
import subprocess
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("distributed", reason="the study extra is not installed (pip install 'rehabvr[study]')")
pytest.importorskip("opensim", reason="the opensim extra is not installed (pip install 'rehabvr[opensim]')")

from app.study import cache  # noqa: E402
from app.study.config import load_study_config, parse_study_config  # noqa: E402
from app.study.discover import discover_sessions  # noqa: E402
from app.study.pipeline import run_study  # noqa: E402
from app.study.runner import StudyInterrupted  # noqa: E402
from app.study.table import read_table  # noqa: E402
from tracking.errors import ConfigError  # noqa: E402

#: (folder, exercise, seed): two sessions of P001 a week apart, one of P002, and one broken recording of P002.
SESSIONS = (("20260105-100000_P001", "squat", 1), ("20260112-100000_P001", "squat", 2), ("P002/20260106-140000_P002", "lifting", 3))
BROKEN = "P002/20260113-140000_P002"


def _simulate(folder: Path, exercise: str, seed: int) -> None:
    from app.cli import main

    assert main(["simulate", "--exercise", exercise, "--duration", "6", "--seed", str(seed), "--output", str(folder)]) == 0


@pytest.fixture(scope="module")
def study_template(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("study")
    for name, exercise, seed in SESSIONS:
        _simulate(root / name, exercise, seed)
    broken = root / BROKEN
    broken.mkdir(parents=True)
    shutil.copy(root / SESSIONS[0][0] / "calibration.toml", broken / "calibration.toml")
    (broken / "session.xdf").write_bytes((root / SESSIONS[0][0] / "session.xdf").read_bytes()[:300])  # truncated file
    (root / "study.toml").write_text('[study]\nname = "test study"\n\n[sessions."P002/20260106-140000_P002"]\nexercise = "lifting"\n',
                                     encoding="utf-8")
    return root


@pytest.fixture
def study(study_template, tmp_path) -> Path:
    shutil.copytree(study_template, tmp_path / "study")
    return tmp_path / "study"


def _same_rows(a: list[dict], b: list[dict], roots: tuple[Path, Path] | None = None) -> None:
    """Rows equal value for value (NaN equal to NaN), same sessions in the same order; error texts compared with
    each study's folder (``roots``) taken out, as they name the files."""
    assert [r["session"] for r in a] == [r["session"] for r in b] and [list(r) for r in a] == [list(r) for r in b]
    for ra, rb in zip(a, b):
        for k in ra:
            va, vb = ra[k], rb[k]
            if roots and k == "error":
                va, vb = va.replace(str(roots[0]), "STUDY"), vb.replace(str(roots[1]), "STUDY")
            same = va == vb or (isinstance(va, float) and math.isnan(va) and math.isnan(vb))
            assert same, (ra["session"], k, va, vb)


def test_trend_and_its_verdict():
    from app.study.report import trend

    x = np.array([0.0, 7.0, 14.0, 21.0])
    rising = trend(x, np.array([40.0, 45.0, 52.0, 56.0]), "week")
    assert rising.slope > 0 and 0 < rising.half_width < rising.slope
    assert rising.verdict(+1) == "improving" and rising.verdict(-1) == "worsening"
    assert trend(x, np.array([40.0, 60.0, 35.0, 50.0]), "week").verdict(+1) == "no clear change"
    assert trend(x, np.zeros(4), "week").verdict(+1) == "no clear change"
    assert trend(x[:2], np.array([1.0, 2.0]), "week").verdict(+1).startswith("two sessions")
    assert trend(x[:1], np.array([1.0]), "week").verdict(+1).startswith("one session")


def test_a_sessions_settings_are_parsed_once_and_again_when_their_file_changes(tmp_path):
    from app.study import cache, steps
    from app.study.discover import SessionSpec

    toml = tmp_path / "rehabvr.toml"
    toml.write_text("[fusion]\nseed = 3\n", encoding="utf-8")
    spec = SessionSpec(name="s", folder=str(tmp_path), recording="", calibration="", subject="P001", date="", exercise="",
                       reference="", mapping="", bones="", joint_model="", config=str(toml), model="")
    first = steps._config(spec)
    assert steps._config(spec) is first and first.fusion.seed == 3
    key = steps.step_key("fuse", spec, {}, cache.Digests())
    toml.write_text("[fusion]\nseed = 4\n", encoding="utf-8")  # edited while a worker (or this process) lives on
    assert steps._config(spec).fusion.seed == 4 and steps.step_key("fuse", spec, {}, cache.Digests()) != key
    toml.unlink()
    with pytest.raises(ConfigError, match="does not exist"):
        steps._config(spec)


def test_study_toml_is_parsed_into_frozen_dataclasses_and_unknown_keys_are_rejected(tmp_path):
    doc = {"study": {"name": "s", "default_lab": "a"}, "labs": {"a": {"calibration": "c.toml"}},
           "sessions": {"x": {"subject": "P014", "date": "2026-01-02", "reference": "r.c3d"}}}
    config = parse_study_config(doc)
    assert config.labs["a"].calibration == "c.toml" and config.sessions["x"].subject == "P014" and config.lab_of("y").calibration == "c.toml"
    with pytest.raises(dataclasses.FrozenInstanceError):
        config.study.name = "other"
    for bad, words in (({"study": {"nmae": "s"}}, "unknown key 'nmae'"), ({"labs": {"a": {"calib": "x"}}}, "unknown key 'calib'"),
                       ({"sessions": {"x": {"subject": "Jean Dupont"}}}, "pseudonymous"),
                       ({"sessions": {"x": {"lab": "b"}}}, "lab 'b'"), ({"sessions": {"x": {"date": "12/01/2026"}}}, "YYYY-MM-DD"),
                       ({"sessions": {"x": {"skip": "yes"}}}, "true or false"), ({"extra": {}}, "unknown key 'extra'")):
        with pytest.raises(ConfigError, match=words):
            parse_study_config(bad)
    (tmp_path / "study.toml").write_text("[study\n", encoding="utf-8")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_study_config(tmp_path)


def test_sessions_are_found_with_subject_date_and_reference(study):
    specs = {s.name: s for s in discover_sessions(study, load_study_config(study))}
    assert sorted(specs) == sorted([n for n, _, _ in SESSIONS] + [BROKEN])
    first = specs["20260105-100000_P001"]
    assert (first.subject, first.date) == ("P001", "2026-01-05") and first.reference.endswith("truth.trc")
    assert specs["P002/20260106-140000_P002"].exercise == "lifting" and specs[BROKEN].reference == ""
    (study / "study.toml").write_text('[sessions."nowhere"]\nsubject = "P9"\n', encoding="utf-8")
    with pytest.raises(ConfigError, match="names no session folder"):
        discover_sessions(study, load_study_config(study))


def test_cache_redoes_only_what_changed_and_a_broken_session_is_isolated(study):
    stages = ("fuse", "validate")  # the cheap steps; the whole pipeline runs in the command test below
    out = run_study(study, workers=0, only=stages)
    rows = {r["session"]: r for r in out.rows}
    assert rows[BROKEN]["status"] == "failed" and "fuse:" in rows[BROKEN]["error"]
    good = [n for n, _, _ in SESSIONS]
    assert all(rows[n]["status"] == "ok" and math.isfinite(rows[n]["val_mean_error_cm"]) for n in good)
    assert rows[good[0]]["knee_flexion_right_range"] > 20  # the take's opening right-foot raises
    broken_steps = [(BROKEN, "fuse"), (BROKEN, "measures")]  # no reference: no validation
    assert sorted(out.run.ran) == sorted([(n, step) for n in good for step in ("fuse", "measures", "validate")] + broken_steps)
    assert out.run.results[(BROKEN, "measures")]["status"] == "skipped" and out.run.cached == []

    again = run_study(study, workers=0, only=stages)  # nothing changed: only the failed session is retried (failures are not cached)
    assert sorted(again.run.ran) == sorted(broken_steps) and len(again.run.cached) == 9
    _same_rows([r for r in again.rows if r["session"] != BROKEN], [r for r in out.rows if r["session"] != BROKEN])

    ref = study / good[1] / "truth.trc"  # a new reference capture for one session: its validation only
    ref.write_text(ref.read_text(encoding="utf-8") + "\n", encoding="utf-8")
    third = run_study(study, workers=0, only=stages)
    assert sorted(third.run.ran) == sorted(broken_steps + [(good[1], "validate")])
    with (study / "study.toml").open("a", encoding="utf-8") as f:
        f.write(f'\n[sessions."{BROKEN}"]\nskip = true\n')
    quiet = run_study(study, workers=0, only=stages)
    assert quiet.planned == 0  # the broken one left out: nothing to do, no cluster
    # the study report is redrawn only when its table (or name, or failures) changed
    key = quiet.report.with_suffix(".key")
    drawn = (quiet.report.stat().st_mtime_ns, key.read_text())
    same = run_study(study, workers=0, only=stages)
    assert (same.report.stat().st_mtime_ns, key.read_text()) == drawn
    key.write_text("something else\n")   # a report whose key does not match what it would show is redrawn
    assert run_study(study, workers=0, only=stages).report.stat().st_mtime_ns != drawn[0] and key.read_text() == drawn[1]


def test_ctrl_c_stops_and_a_rerun_resumes(study, monkeypatch):
    import app.study.runner as runner

    calls = []
    real = runner.run_step

    def interrupted(*args):
        calls.append((args[1].name, args[0]))
        if len(calls) == 3:
            raise KeyboardInterrupt
        return real(*args)

    monkeypatch.setattr(runner, "run_step", interrupted)
    with pytest.raises(StudyInterrupted, match="stopped after 2 of 8 steps"):
        run_study(study, workers=0, only=("fuse",))
    monkeypatch.setattr(runner, "run_step", real)
    out_root = study / "results"
    spec = discover_sessions(study, load_study_config(study))[0]
    (cache.session_dir(out_root, spec) / ".fuse.deadbeef.tmp").mkdir()  # what a step killed mid-write leaves
    resumed = run_study(study, workers=0, only=("fuse",))
    assert calls[:2] == [(spec.name, "fuse"), (spec.name, "measures")]
    assert sorted(resumed.run.ran) == sorted(k for k, p in resumed.run.results.items() if k[0] != spec.name)
    assert len(resumed.run.cached) == 2 and not list(out_root.glob("sessions/*/.*.tmp"))


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_localcluster_with_two_workers_and_in_process_give_identical_tables(study, tmp_path):
    shutil.copytree(study, tmp_path / "copy")
    stages = ("fuse", "validate", "kinematics")  # every table column (the report step adds only its link)
    local = run_study(study, workers=0, only=stages)
    from distributed import LocalCluster

    # an existing cluster given by its address (as --scheduler does), of two worker processes on 127.0.0.1
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None) as lc:
        cluster = run_study(tmp_path / "copy", scheduler=lc.scheduler_address, only=stages)
    assert "(2 workers)" in cluster.where and len(cluster.run.ran) == len(local.run.ran)
    a, b = read_table(local.table).to_pylist(), read_table(cluster.table).to_pylist()
    assert len(a) == len(SESSIONS) + 1
    _same_rows(a, b, (study.resolve(), (tmp_path / "copy").resolve()))
    # the study report's figures were drawn on the workers there, here in this process: the same pages
    pages = [o.report.read_text(encoding="utf-8").replace(str(root.resolve()), "STUDY")
             for o, root in ((local, study), (cluster, tmp_path / "copy"))]
    assert pages[0] == pages[1] and pages[0].count("<img") == 2
    # a subject's figure drawn from its sessions' step results (on a worker, before the session reports) is drawn
    # from the same values as the report's rows, so the cluster keeps it
    from app.study.pipeline import FIGURE_STEPS
    from app.study.report import figure_inputs, subject_figure_of_results, subject_panels

    mine = [s for s in local.sessions if s.subject == "P001"]
    keys = [(s.name, step) for s in mine for step in FIGURE_STEPS if (s.name, step) in local.run.results]
    drawn = subject_figure_of_results(mine, str(study / "results"), keys, [local.run.results[k] for k in keys])
    ((_, rows, measures),) = [p for p in subject_panels(local.rows) if p[0] == "P001"]
    assert drawn[0] == figure_inputs(rows, measures)
    # OpenSim runs in a child kept by each process: its CPU is counted in the step's result
    for out in (local, cluster):
        kin = [r for (_, step), r in out.run.results.items() if step == "kinematics" and r["status"] == "ok"]
        assert len(kin) == len(SESSIONS) and all(r["child_cpu_s"] > 0.1 for r in kin), [r["child_cpu_s"] for r in kin]


def test_a_figure_drawn_while_the_steps_ran_is_kept_only_when_drawn_from_the_reports_rows(monkeypatch):
    from app.study import report
    from app.study.pipeline import _study_html_on
    from app.study.report import figure_inputs, study_html_of_figures, subject_panels

    rows = [{"subject": s, "date": d, "session": f"{s}-{d}", "knee_flexion_left_range": v, "status": "ok"}
            for s, d, v in (("P001", "2026-01-05", 40.0), ("P001", "2026-01-12", 45.0), ("P002", "2026-01-06", 30.0))]
    panels = {subject: (mine, measures) for subject, mine, measures in subject_panels(rows)}
    stale = [dict(r, knee_flexion_left_range=1.0) for r in panels["P002"][0]]  # drawn before a step changed its value
    early = {"P001": (figure_inputs(*panels["P001"]), "P001-drawn-early"),
             "P002": (figure_inputs(stale, panels["P002"][1]), "P002-drawn-from-other-rows")}
    drawn = []
    real = report.subject_figure
    monkeypatch.setattr(report, "subject_figure", lambda mine, measures: drawn.append(mine[0]["subject"]) or real(mine, measures))
    page = study_html_of_figures("t", rows, [], early)  # what the task on a worker returns
    assert "P001-drawn-early" in page and "P002-drawn-from-other-rows" not in page and drawn == ["P002"]
    assert page.count("<img") == 2
    assert _study_html_on(None, "t", rows, [], early) is None  # in-process: built here, every figure drawn here


class _Submitted:
    def __init__(self, value):
        self.value = value

    def result(self):
        return self.value


class _PageClient:
    """The one call ``_study_html_on`` makes of a Dask client; ``lost``: the connection is gone."""

    def __init__(self, lost=False):
        self.lost, self.args = lost, None

    def submit(self, func, *args, pure=True, priority=0):
        self.args = args
        if self.lost:
            raise OSError("connection lost")
        return _Submitted("the page")


def test_the_study_page_task_gets_the_figures_that_did_not_fail_and_a_lost_cluster_leaves_it_to_this_process():
    from types import SimpleNamespace

    from app.study.pipeline import _study_html_on

    early = {"P001": SimpleNamespace(status="error"), "P002": SimpleNamespace(status="finished")}
    client = _PageClient()
    assert _study_html_on(client, "t", [], [], early) == "the page" and list(client.args[3]) == ["P002"]  # P001 drawn again
    assert _study_html_on(_PageClient(lost=True), "t", [], [], early) is None  # then built in this process


class _Dom(HTMLParser):
    def __init__(self):
        super().__init__()
        self.links, self.text, self.imgs = [], [], 0

    def handle_starttag(self, tag, attrs):
        attrs = dict(attrs)
        if tag == "a":
            self.links.append(attrs.get("href", ""))
        if tag == "img":
            self.imgs += 1

    def handle_data(self, data):
        self.text.append(data)


@pytest.mark.slow
@pytest.mark.timeout(900)
@pytest.mark.skipif(shutil.which("chromium") is None, reason="headless Chromium is not installed (apt-get install chromium)")
def test_study_command_writes_the_table_and_a_report_chromium_shows(study, capsys):
    from PIL import Image

    from app.cli import main

    assert main(["study", str(study), "--workers", "0"]) == 1  # the broken session fails, the others are done
    printed = capsys.readouterr().out
    assert "4 sessions" in printed and "1 failed" in printed and BROKEN in printed
    results = study / "results"
    assert {p.name for p in results.iterdir()} >= {"study.parquet", "study.csv", "study_report.html", "sessions"}
    page = results / "study_report.html"
    chrome = ["chromium", "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking", "--no-first-run"]
    dom = subprocess.run([*chrome, "--dump-dom", page.as_uri()], capture_output=True, text=True, timeout=120, check=False).stdout
    parsed = _Dom()
    parsed.feed(dom)
    text = " ".join(parsed.text)
    for needle in ("Subject P001", "Subject P002", "Trends across sessions", "knee flexion range, left", "per week",
                   "peak trunk flexion", "Sessions with errors", "20260112-100000_P001"):
        assert needle in text, needle
    reports = [h for h in parsed.links if h.endswith("report.html")]
    assert len(reports) == len(SESSIONS) and all((results / h).is_file() for h in reports)
    assert parsed.imgs == 2  # one figure per subject
    session_html = (results / reports[0]).read_text(encoding="utf-8")
    assert "Joint angles from the OpenSim model" in session_html and "Validation against the reference" in session_html
    shot = results / "shot.png"
    subprocess.run([*chrome, "--window-size=1100,1600", f"--screenshot={shot}", page.as_uri()], capture_output=True, timeout=120,
                   check=False)
    pixels = np.asarray(Image.open(shot).convert("L"), dtype=float)
    assert pixels.shape[1] == 1100 and pixels.std() > 10  # tables and figures, not a blank page


def _worker_settings() -> tuple:
    import os

    import dask

    return (dask.config.get("distributed.worker.profile.enabled"), dask.config.get("distributed.admin.tick.interval"),
            os.environ.get("MALLOC_TRIM_THRESHOLD_"))


def test_the_studys_localcluster_runs_without_the_profiler_the_fast_ticks_and_the_malloc_trim_threshold(monkeypatch):
    from app.study.runner import LOCAL_CLUSTER_CONFIG, open_client

    monkeypatch.delenv("MALLOC_TRIM_THRESHOLD_", raising=False)  # (a LocalCluster started with Dask's defaults sets it here)
    client, cluster = open_client(workers=1)
    try:
        settings = set(client.run(_worker_settings).values())
        scheduler_tick = cluster.scheduler._tick_interval  # the scheduler (in this process) got them too
    finally:
        client.close()
        cluster.close()
    # the worker allocates as a plain process does: no fixed trim threshold (which turns off glibc's adaptive mmap one)
    assert settings == {(False, LOCAL_CLUSTER_CONFIG["distributed.admin.tick.interval"], None)}
    assert scheduler_tick == 1.0
