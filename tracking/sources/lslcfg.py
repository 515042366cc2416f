"""A private slice of LSL ports for loopback tests and benchmarks.

liblsl finds loopback outlets by asking every port of its config's range
(``BasePort``, ``PortRange``: 32 ports by default) on 127.0.0.1.  Every LSL
process on the machine takes ports from that one range, so on a busy machine it
fills up and an outlet bound outside it is silently never found.  A process
tree that keeps its streams to itself (a test scenario, a benchmark and the
nodes it spawns) can use the shipped loopback config with a port range of its
own — still nothing but 127.0.0.1.  A port range alone does not keep streams apart: every outlet on the
machine also answers the multicast query on the one ``MulticastPort``, whatever its range, so a resolver would
still find another test's streams.  What liblsl filters on is the session: a query carries the resolver's
``SessionID`` and only outlets of that session answer.  The private config therefore also names a session of
its own, the same each time for one folder.  The template is the loopback config the
process uses (``LSLAPICFG``, which ``app.lslconfig.use_loopback`` points at the
shipped one) unless one is given.
"""

from __future__ import annotations

import hashlib
import os
import re
from pathlib import Path

#: Ports in a private range, and where the private ranges start (well below the ephemeral ports).
PRIVATE_PORT_RANGE = 64
PRIVATE_PORT_BASE = 20000
PRIVATE_SLOTS = 150


def private_loopback_config(folder: str | os.PathLike, slot: int | None = None, template: str | os.PathLike | None = None) -> Path:
    """Write the loopback config ``template`` (default: the one LSLAPICFG names) with its own port range and its own LSL
    session into ``folder``; returns its path (set LSLAPICFG to it, for this process and every one it starts)."""
    slot = os.getpid() % PRIVATE_SLOTS if slot is None else int(slot) % PRIVATE_SLOTS
    base = PRIVATE_PORT_BASE + slot * PRIVATE_PORT_RANGE
    if template is None:
        if not os.environ.get("LSLAPICFG"):
            raise RuntimeError("LSLAPICFG names no loopback config to take a private port range of (app.lslconfig.use_loopback())")
        template = os.environ["LSLAPICFG"]
    text = Path(template).read_text(encoding="utf-8")
    if "[ports]\n" not in text or "127.0.0.1" not in text:
        raise RuntimeError(f"{template} is not the expected loopback config")
    lines = [ln for ln in text.splitlines() if ln.split("=")[0].strip() not in ("BasePort", "PortRange")]
    text = "\n".join(lines) + "\n"
    text = text.replace("[ports]\n", f"[ports]\nBasePort = {base}\nPortRange = {PRIVATE_PORT_RANGE}\n", 1)
    # one session per folder: a test writing the folder's config again (for each node it starts) stays in it
    session = f"rehabvr-private-{slot}-{hashlib.sha1(str(Path(folder).resolve()).encode()).hexdigest()[:10]}"
    if re.search(r"^\s*SessionID\s*=", text, flags=re.M):
        text = re.sub(r"^\s*SessionID\s*=.*$", f"SessionID = {session}", text, count=1, flags=re.M)
    elif "[lab]\n" in text:
        text = text.replace("[lab]\n", f"[lab]\nSessionID = {session}\n", 1)
    else:
        text += f"[lab]\nSessionID = {session}\n"
    path = Path(folder) / "lsl_loopback_private.cfg"
    path.write_text(text, encoding="utf-8")
    return path
