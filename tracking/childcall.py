"""One function call in a fresh child Python: for libraries this process must not run itself.

Two uses today: OpenSim (``tracking.analysis.opensim_process``: it and ezc3d break each other in one process) and
ezc3d's parse of a C3D (``tracking.io.c3d``: it can crash or hang on a corrupted file, and holds ~13 × the file in
memory while it parses).  ``run_in_child(purpose, func, *args)`` pickles the call to ``python -m tracking.childcall``,
waits (optionally with a timeout) and returns the result, or raises the exception the function raised there.  A child
that dies without answering (a signal, an exit, a timeout) is ``ChildCallError``, which says how it ended.  Inside a
child of the same ``purpose`` a call runs in place, so nested calls do not start grandchildren.  The function must be
importable by module and name, and its arguments and result must pickle.

``call_in_server(purpose, func, *args)`` is the same call made in a child kept alive for the next ones (``ChildServer``,
one per purpose and process): a study worker pays the child's start (Python, numpy, ``import opensim``: ~0.7 s of CPU)
once instead of once per session.  The child reads pickled calls from a pipe and answers on another; what the called
code prints (Python or C++) goes to a log file, not into the answers.  A server child that dies or times out is
``ChildCallError`` as above, and the next call starts a fresh one; the child ends when its parent closes it, exits
(``atexit``) or dies (the request pipe reaches its end).
"""

from __future__ import annotations

import atexit
import importlib
import os
import pickle
import resource
import select
import struct
import subprocess
import sys
import tempfile
import threading
import time
import weakref
from collections.abc import Callable
from pathlib import Path
from typing import Any

from tracking.errors import RehabvrError

#: The child's environment names its purpose here.
CHILD_ENV = "REHABVR_CHILD_PURPOSE"
_ROOT = Path(__file__).resolve().parents[1]


class ChildCallError(RehabvrError):
    """The child ended without an answer.

    how : "timed out after N s", "killed by signal N", "exited with code N: <its last lines>", …
    signal : the signal that killed it, or None;  timed_out : whether the timeout ended it
    """

    def __init__(self, message: str, how: str = "", signal: int | None = None, timed_out: bool = False) -> None:
        super().__init__(message)
        self.how, self.signal, self.timed_out = how, signal, timed_out

    def __reduce__(self):
        return type(self), (str(self), self.how, self.signal, self.timed_out)


def in_child(purpose: str) -> bool:
    return os.environ.get(CHILD_ENV) == purpose


def run_in_child(purpose: str, func: Callable[..., Any], *args: Any, timeout: float | None = None, **kwargs: Any) -> Any:
    """``func(*args, **kwargs)`` in a fresh child Python (in place inside a child of this ``purpose``)."""
    if in_child(purpose):
        return func(*args, **kwargs)
    with tempfile.TemporaryDirectory(prefix=f"rehabvr-{purpose}-") as tmp:
        request, result = Path(tmp) / "call.pkl", Path(tmp) / "result.pkl"
        request.write_bytes(pickle.dumps((func.__module__, func.__qualname__, args, kwargs)))
        env = _child_env(purpose)
        what = f"the {purpose} process for {func.__qualname__}"
        try:
            proc = subprocess.run([sys.executable, "-m", "tracking.childcall", str(request), str(result)],
                                  env=env, stdin=subprocess.DEVNULL, capture_output=True, text=True, timeout=timeout)
        except subprocess.TimeoutExpired:
            raise ChildCallError(f"{what} did not finish in {timeout:.0f} s", f"timed out after {timeout:.0f} s", timed_out=True) from None
        if not result.exists():
            tail = (proc.stderr or proc.stdout or "").strip().splitlines()[-3:]
            signal = -proc.returncode if proc.returncode < 0 else None
            how = f"killed by signal {signal}" if signal else f"exited with code {proc.returncode}{': ' + ' | '.join(tail) if tail else ''}"
            raise ChildCallError(f"{what} ended without a result ({how})", how, signal)
        try:
            ok, value = pickle.loads(result.read_bytes())
        except Exception as exc:  # noqa: BLE001 — e.g. an exception class whose arguments do not round-trip
            raise ChildCallError(f"{what}: its answer could not be read ({exc})", "answer unreadable") from None
    if ok:
        return value
    raise value


def _child_env(purpose: str) -> dict[str, str]:
    env = dict(os.environ, **{CHILD_ENV: purpose})
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(_ROOT), env.get("PYTHONPATH", "")) if p)
    return env


#: A server message: its length (big-endian unsigned 64-bit), then that many bytes of pickle.
_HEADER = struct.Struct(">Q")


def _write_message(fd: int, data: bytes) -> None:
    view = memoryview(_HEADER.pack(len(data)) + data)
    while view:
        view = view[os.write(fd, view):]


def _read_exact(fd: int, n: int, deadline: float | None) -> bytes | None:
    chunks, got = [], 0
    while got < n:
        if deadline is not None:
            left = deadline - time.monotonic()
            if left <= 0 or not select.select([fd], [], [], left)[0]:
                raise TimeoutError
        chunk = os.read(fd, min(n - got, 1 << 20))
        if not chunk:
            return None
        chunks.append(chunk)
        got += len(chunk)
    return b"".join(chunks)


def _read_message(fd: int, deadline: float | None = None) -> bytes | None:
    """One message's bytes; None when the other end closed (before or inside a message).  TimeoutError past deadline."""
    header = _read_exact(fd, _HEADER.size, deadline)
    return None if header is None else _read_exact(fd, _HEADER.unpack(header)[0], deadline)


class ChildServer:
    """A child Python kept alive to answer one call after another (the calls of one ``purpose`` in this process).

    preload : modules the child imports as soon as it starts, before it reads the first call
    cpu_s : the live child's CPU seconds (user+sys, its own children included) as of its last answer
    peak_rss_mib : the peak resident memory of the child that gave the last answer, MiB
    starts, calls : how many children were started and how many calls answered, over this server's life
    """

    def __init__(self, purpose: str, preload: tuple[str, ...] = ()) -> None:
        self.purpose, self.preload = purpose, tuple(preload)
        self._proc: subprocess.Popen | None = None
        self._log = None
        self._lock = threading.Lock()
        self._owner = os.getpid()
        self.cpu_s, self.starts, self.calls = 0.0, 0, 0
        self.peak_rss_mib = 0.0
        _ALL.add(self)

    @property
    def alive(self) -> bool:
        return self._proc is not None and self._proc.poll() is None and self._owner == os.getpid()

    @property
    def pid(self) -> int | None:
        return self._proc.pid if self.alive else None

    def start(self) -> None:
        """Start the child unless it runs; returns at once (the child imports ``preload`` meanwhile)."""
        if self._owner != os.getpid():  # a forked copy of this process: the child belongs to the original
            self._proc, self._log, self._owner = None, None, os.getpid()
        if self.alive:
            return
        self._reap()
        self._log = tempfile.TemporaryFile(prefix=f"rehabvr-{self.purpose}-server-")
        self._proc = subprocess.Popen([sys.executable, "-m", "tracking.childcall", "--serve", *self.preload],
                                      env=_child_env(self.purpose), stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                      stderr=self._log)
        self.starts += 1
        self.cpu_s = 0.0

    def call(self, func: Callable[..., Any], *args: Any, timeout: float | None = None, **kwargs: Any) -> Any:
        """``func(*args, **kwargs)`` in the child: its result, or the exception it raised; ChildCallError if it died."""
        request = pickle.dumps((func.__module__, func.__qualname__, args, kwargs))
        what = f"the {self.purpose} process for {func.__qualname__}"
        with self._lock:
            self.start()
            proc = self._proc
            try:
                _write_message(proc.stdin.fileno(), request)
                reply = _read_message(proc.stdout.fileno(), None if timeout is None else time.monotonic() + timeout)
            except BrokenPipeError:
                reply = None
            except TimeoutError:
                self._reap(kill=True)
                raise ChildCallError(f"{what} did not finish in {timeout:g} s", f"timed out after {timeout:g} s",
                                     timed_out=True) from None
            except BaseException:  # Ctrl-C while it works: its state is unknown, so it ends; the next call starts anew
                self._reap(kill=True)
                raise
            if reply is None:
                code, tail = self._reap(kill=False)
                signal = -code if code < 0 else None
                how = f"killed by signal {signal}" if signal else f"exited with code {code}{': ' + ' | '.join(tail) if tail else ''}"
                raise ChildCallError(f"{what} ended without a result ({how})", how, signal)
            self.cpu_s, self.peak_rss_mib, answer = pickle.loads(reply)
            self.calls += 1
        try:
            ok, value = pickle.loads(answer)
        except Exception as exc:  # noqa: BLE001
            raise ChildCallError(f"{what}: its answer could not be read ({exc})", "answer unreadable") from None
        if ok:
            return value
        raise value

    def close(self, timeout: float = 10.0) -> None:
        """End the child: it sees its request pipe close and exits (killed if it has not after ``timeout`` s)."""
        with self._lock:
            if self.alive:
                self._proc.stdin.close()
                try:
                    self._proc.wait(timeout)
                except subprocess.TimeoutExpired:
                    pass
            self._reap(kill=True)

    def _reap(self, kill: bool = False) -> tuple[int, list[str]]:
        """Wait for the child (killing it first if asked); (its exit code, the last lines it logged)."""
        proc, log, self._proc, self._log = self._proc, self._log, None, None
        self.cpu_s = 0.0  # once waited for, its CPU is counted in this process's RUSAGE_CHILDREN
        code, tail = 0, []
        if proc is not None and self._owner == os.getpid():
            if kill and proc.poll() is None:
                proc.kill()
            code = proc.wait()
            for pipe in (proc.stdin, proc.stdout):
                if pipe is not None and not pipe.closed:
                    try:
                        pipe.close()
                    except OSError:  # a broken pipe's unflushed bytes
                        pass
        if log is not None:
            log.seek(max(0, log.seek(0, os.SEEK_END) - 4096))
            tail = log.read().decode("utf-8", "replace").strip().splitlines()[-3:]
            log.close()
        return code, tail


_SERVERS: dict[str, ChildServer] = {}
#: Every server of this process, for the CPU count and the end at exit.
_ALL: weakref.WeakSet[ChildServer] = weakref.WeakSet()


def server(purpose: str, preload: tuple[str, ...] = ()) -> ChildServer:
    """This process's server child of ``purpose`` (made on first use, with ``preload``; started on its first call)."""
    if purpose not in _SERVERS:
        _SERVERS[purpose] = ChildServer(purpose, preload)
    return _SERVERS[purpose]


def call_in_server(purpose: str, func: Callable[..., Any], *args: Any, timeout: float | None = None, **kwargs: Any) -> Any:
    """``run_in_child``'s call, made in this process's long-lived child of ``purpose`` (in place inside that child)."""
    if in_child(purpose):
        return func(*args, **kwargs)
    return server(purpose).call(func, *args, timeout=timeout, **kwargs)


def close_servers() -> None:
    """End every server child of this process (also run at exit)."""
    for s in list(_ALL):
        s.close()


atexit.register(close_servers)


def peak_rss_mib() -> float:
    """This process's peak resident memory, MiB: Linux's VmHWM, which starts afresh at exec (``ru_maxrss`` of a child
    made by fork and exec can keep the parent's resident size at the fork), else ``ru_maxrss``."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def children_cpu() -> float:
    """User+sys CPU seconds of this process's children: those waited for, and the live server children's so far."""
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime + sum(s.cpu_s for s in list(_ALL) if s.alive)


def _resolve(module: str, qualname: str) -> Callable[..., Any]:
    obj: Any = importlib.import_module(module)
    for part in qualname.split("."):
        obj = getattr(obj, part)
    return obj


def _answer(value: tuple[bool, Any], qualname: str) -> bytes:
    """The pickled (ok, value) of a call; an exception that does not pickle is described instead."""
    try:
        return pickle.dumps(value)
    except Exception as exc:  # noqa: BLE001
        return pickle.dumps((False, ChildCallError(f"{qualname} failed in the child process: {value[1]!r} ({exc})", "unpicklable")))


def _call(module: str, qualname: str, args: tuple, kwargs: dict) -> tuple[bool, Any]:
    try:
        return True, _resolve(module, qualname)(*args, **kwargs)
    except BaseException as exc:  # noqa: BLE001 — every exception goes back to the parent, which raises it
        return False, exc


def _main(request: str, result: str) -> int:
    module, qualname, args, kwargs = pickle.loads(Path(request).read_bytes())
    Path(result).write_bytes(_answer(_call(module, qualname, args, kwargs), qualname))
    return 0


def _serve(preload: list[str]) -> int:
    """A server child's loop: answer each pickled call on the request pipe (fd 0) on the answer pipe (fd 1)."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle: it ends this child if it must
    requests, answers = os.dup(0), os.dup(1)
    devnull = os.open(os.devnull, os.O_RDONLY)
    os.dup2(devnull, 0)
    os.close(devnull)
    os.dup2(2, 1)  # what the called code prints (Python or C++) goes to the log, not into the answers
    for name in preload:  # the slow imports, done while the parent is still busy with something else
        try:
            importlib.import_module(name)
        except Exception:  # noqa: BLE001 — the call that needs it raises it with its own sentence
            pass
    while (message := _read_message(requests)) is not None:
        module, qualname, args, kwargs = pickle.loads(message)
        answer = _answer(_call(module, qualname, args, kwargs), qualname)
        me, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
        _write_message(answers, pickle.dumps((me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime, peak_rss_mib(), answer)))
    return 0


if __name__ == "__main__":
    if sys.argv[1:2] == ["--serve"]:
        sys.exit(_serve(sys.argv[2:]))
    sys.exit(_main(*sys.argv[1:3]))
