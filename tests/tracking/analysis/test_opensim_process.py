"""The long-lived child of ``tracking.childcall`` (``ChildServer``) and the OpenSim calls made through it.

A server child is reused across calls, a crash or a timeout is one clear ``ChildCallError`` and the next call gets a
fresh child, what the called code prints does not corrupt the answers, and the child ends with its parent (at exit, and
when the parent is killed).  The generic tests use a purpose of their own, not OpenSim's, so they import nothing heavy.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from tracking.analysis import opensim_process
from tracking.childcall import ChildCallError, ChildServer, children_cpu

ROOT = Path(__file__).resolve().parents[3]


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    stat = Path(f"/proc/{pid}/stat")
    return not (stat.exists() and stat.read_text().split(")")[-1].split()[0] == "Z")  # a zombie has exited


def _gone_within(pid: int, seconds: float) -> bool:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        if not _alive(pid):
            return True
        time.sleep(0.05)
    return not _alive(pid)


def _burn(n: int) -> int:
    return sum(i * i for i in range(n))


def _shout(text: str) -> str:
    print(text)  # Python's stdout
    os.write(1, b"raw bytes on fd 1\n")  # what a C++ library would do
    return text.upper()


@pytest.fixture
def srv():
    s = ChildServer("test-server")
    yield s
    s.close()


def test_one_child_answers_every_call_and_its_cpu_is_counted(srv):
    before = children_cpu()
    first = srv.call(os.getpid)
    assert first != os.getpid()
    assert srv.call(_burn, 200_000) == sum(i * i for i in range(200_000))
    assert srv.call(os.getpid) == first, "a second child was started for the second call"
    assert (srv.starts, srv.calls) == (1, 3)
    assert srv.cpu_s > 0 and children_cpu() - before >= srv.cpu_s - 1e-6  # the live child's CPU counts, reported with its answers
    assert 5 < srv.peak_rss_mib < 2000


def test_the_called_functions_exception_is_raised_here_and_the_child_stays(srv):
    pid = srv.call(os.getpid)
    with pytest.raises(ValueError, match="invalid literal"):
        srv.call(int, "not a number")
    assert srv.call(os.getpid) == pid


def test_prints_of_the_called_code_do_not_corrupt_the_answers(srv):
    assert srv.call(_shout, "hello") == "HELLO"
    assert srv.call(_burn, 10) == 285


def test_a_crash_is_one_clear_error_and_the_next_call_starts_a_new_child(srv):
    pid = srv.call(os.getpid)
    with pytest.raises(ChildCallError, match=r"test-server process for kill ended without a result \(killed by signal 9\)") as err:
        srv.call(os.kill, pid, signal.SIGKILL)
    assert err.value.signal == signal.SIGKILL and not err.value.timed_out
    with pytest.raises(ChildCallError, match=r"exited with code 3"):
        srv.call(os._exit, 3)
    again = srv.call(os.getpid)
    assert again not in (pid, os.getpid()) and srv.starts == 3


def test_a_call_past_its_timeout_ends_the_child(srv):
    pid = srv.call(os.getpid)
    with pytest.raises(ChildCallError, match=r"did not finish in 0.5 s") as err:
        srv.call(time.sleep, 30, timeout=0.5)
    assert err.value.timed_out
    assert _gone_within(pid, 5.0)
    assert srv.call(_burn, 3) == 5  # a fresh child


def test_close_ends_the_child(srv):
    pid = srv.call(os.getpid)
    srv.close()
    assert not srv.alive and _gone_within(pid, 5.0)


@pytest.mark.parametrize("ending", ["exit", "killed"])
def test_the_child_ends_with_its_parent(ending, tmp_path):
    """A parent that exits (atexit closes the server) or is killed (the child reads the end of its request pipe)."""
    script = textwrap.dedent(f"""
        import os, sys, time
        from tracking.childcall import call_in_server
        print(call_in_server("test-server", os.getpid), flush=True)
        if {ending == "killed"!r}:
            time.sleep(60)
    """)
    proc = subprocess.Popen([sys.executable, "-c", script], cwd=ROOT, stdout=subprocess.PIPE, text=True,
                            env=dict(os.environ, PYTHONPATH=str(ROOT)))
    child = int(proc.stdout.readline())
    assert _alive(child)
    if ending == "killed":
        proc.kill()
    proc.wait(30)
    assert _gone_within(child, 10.0), f"the server child outlived its parent ({ending})"


def test_opensim_calls_share_one_child():
    pid = opensim_process.run_isolated(os.getpid)
    assert pid != os.getpid()
    assert opensim_process.run_isolated(os.getpid) == pid
    assert opensim_process.server(opensim_process.PURPOSE).preload == opensim_process.PRELOAD
