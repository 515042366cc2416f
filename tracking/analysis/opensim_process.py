"""OpenSim in a process of its own: the functions that call OpenSim run in a child Python when called from anywhere else.

Why: OpenSim's and ezc3d's Python wrappers are both SWIG modules, and SWIG's C++ conversion helpers keep each
container type's description in a template static (``swig::traits_info<std::vector<std::string>>``, …).  On Linux
such statics are process-wide unique symbols, so the first of the two libraries to convert a ``std::vector`` from
Python fixes the description for both, and the other's overloads stop matching its own objects: after an ezc3d C3D
write, ``TimeSeriesTableVec3.setColumnLabels`` raises TypeError; after an OpenSim IK, ezc3d's ``Parameter.set`` does
(one ``rehabvr study`` worker that validates against a C3D and then runs IK hit it).  Neither wrapper can be changed
here, so the process boundary keeps them apart.  The child is started once per process and kept for every later call
(``tracking.childcall.ChildServer``): its start (Python, numpy, ``import opensim``, the kinematics module: ~0.7 s of
CPU) was paid per session in a study before.  ``prestart()`` starts it early, so those imports overlap other work.

``opensim_isolated`` wraps a module-level function: called in the parent it runs the call in a child
(``tracking.childcall``, the project's one way of calling a function in a child Python) and returns its result or
re-raises its exception; called inside the child it simply runs.  A child that crashes is ``ChildCallError`` for that
call, and the next call starts a new one.  Arguments and results must pickle (paths, arrays,
dataclasses).
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any, TypeVar

from tracking.childcall import call_in_server, in_child, server

#: The child's purpose (``tracking.childcall``): OpenSim calls made inside it run in place.
PURPOSE = "opensim"
#: What the child imports as soon as it starts (the slow part of its start).
PRELOAD = ("numpy", "opensim", "tracking.analysis.kinematics")

F = TypeVar("F", bound=Callable[..., Any])


def run_isolated(func: Callable[..., Any], *args: Any, **kwargs: Any) -> Any:
    """``func(*args, **kwargs)`` in the OpenSim child process (here when already in it); its result, or its exception."""
    server(PURPOSE, PRELOAD)
    return call_in_server(PURPOSE, func, *args, **kwargs)


def prestart() -> None:
    """Start this process's OpenSim child now (it imports ``PRELOAD`` while the caller goes on)."""
    if not in_child(PURPOSE):
        server(PURPOSE, PRELOAD).start()


def opensim_isolated(func: F) -> F:
    """Decorator: ``func`` always runs in the OpenSim child process (see the module docstring)."""
    # the child finds the function by module and name; the wrapper is what that name holds, and in the child it runs func
    @functools.wraps(func)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        if in_child(PURPOSE):
            return func(*args, **kwargs)
        return run_isolated(wrapper, *args, **kwargs)

    return wrapper  # type: ignore[return-value]
