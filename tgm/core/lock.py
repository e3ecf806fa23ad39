"""Exclusive locks on folders and stores, so two runs never write one work folder or one tracking store at once.

A lock is an ``flock`` on a small file that also records its holder (pid, host, start time, command): a second run
waits up to ``wait_s`` and then refuses with a message naming the holder. The kernel drops the lock when its
process dies (``kill -9`` included), so a crashed run never leaves a stale lock behind. Within one process a lock is
re-entrant (the CLI takes it before the flow, and the flow takes it again).
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import socket
import sys
import threading
import time
from pathlib import Path

_held: dict[str, list] = {}        # lock path -> [fd, depth], this process's locks
_guard = threading.Lock()


class LockBusy(RuntimeError):
    """Another live process holds the lock; the message names it."""


def _holder() -> dict:
    return {"pid": os.getpid(), "host": socket.gethostname(), "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
            "command": " ".join(sys.argv)[:300]}


def _parse_holder(text: str) -> dict | None:
    try:
        h = json.loads(text)
        return h if all(k in h for k in ("pid", "host", "started", "command")) else None
    except (ValueError, TypeError):
        return None


def describe_holder(text: str) -> str:
    h = _parse_holder(text)
    return f"pid {h['pid']} on {h['host']} since {h['started']} ({h['command']})" if h else "an unknown process"


def _read_holder(fd: int, tries: int = 20, pause_s: float = 0.05) -> str:
    """The holder's record; a holder that has just taken the lock writes it a moment later, so an empty or partial
    record is read again (up to ``tries`` times)."""
    for _ in range(tries):
        text = os.pread(fd, 4096, 0).decode(errors="replace")
        if _parse_holder(text) is not None:
            break
        time.sleep(pause_s)
    return text


@contextlib.contextmanager
def exclusive(path: str | Path, what: str, wait_s: float = 0.0, poll_s: float = 0.2):
    """Hold the lock file ``path`` for the block. ``what`` names the locked thing in the refusal message."""
    path = Path(path).resolve()
    key = str(path)
    with _guard:
        if key in _held:
            _held[key][1] += 1
            reentered = True
        else:
            reentered = False
    if reentered:
        try:
            yield
        finally:
            with _guard:
                _held[key][1] -= 1
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    deadline = time.monotonic() + max(0.0, wait_s)
    while True:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            break
        except BlockingIOError:
            if time.monotonic() >= deadline:
                holder = _read_holder(fd)
                os.close(fd)
                waited = f" after waiting {wait_s:.0f} s" if wait_s else ""
                raise LockBusy(f"{what} is in use by another run: {describe_holder(holder)}{waited}; wait for it "
                               f"to end or use another one (lock file {path})") from None
            time.sleep(poll_s)
    os.ftruncate(fd, 0)
    os.pwrite(fd, json.dumps(_holder()).encode(), 0)
    with _guard:
        _held[key] = [fd, 1]
    try:
        yield
    finally:
        with _guard:
            _held[key][1] -= 1
            last = _held[key][1] == 0
            if last:
                del _held[key]
        if last:
            with contextlib.suppress(OSError):
                os.ftruncate(fd, 0)
            fcntl.flock(fd, fcntl.LOCK_UN)
            os.close(fd)
