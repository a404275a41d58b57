"""How the project's processes live and end, without rclpy: what a launcher (``tissue-graph``,
``tissue-experiment``) and the nodes it starts agree on (a node ends with its launcher, an
orphan's clean-up is bounded), when this process started, and the exit statuses of a run a
signal stopped and of a failed write. (Process lifetime, not ROS launch.)

Launchers start nodes in sessions of their own (so Ctrl-C reaches them through the launcher,
in order); a launcher killed outright (SIGKILL, out of memory) would leave them serving on,
orphaned, on its DDS domain, where the next run on that domain would meet them. So a launcher
names itself in ``LAUNCHER_ENV`` and each node asks Linux for SIGTERM when it dies.
"""
from __future__ import annotations

import ctypes
import os
import signal
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

LAUNCHER_ENV = "TISSUE_LAUNCHER_PID"
"""The process id of the launcher that started this node."""
INTERRUPTED = 130
"""The exit status (128 + SIGINT) of a run a signal stopped: a runner, a replay, the study, and
what a study records for a condition its Ctrl-C cut short."""
IO_ERROR = os.EX_IOERR
"""The exit status (74) of a node whose write failed while it ran (a full disk), after one
FATAL line naming the path, so a launcher can tell it from other failures."""
ORPHAN_CLEANUP_S = 10
"""How long a node whose launcher died gets to clean up (close its files) before it ends: what
a living launcher would wait before SIGKILL (``graph.stop_processes``)."""
_PR_SET_PDEATHSIG = 1


@contextmanager
def writing(path: Path | str) -> Iterator[None]:
    """A failed write inside names ``path``: a file object's ``OSError`` (a full disk) carries
    no file name, and the FATAL line (``IO_ERROR``) must say where."""
    try:
        yield
    except OSError as err:
        if err.filename is not None:
            raise
        raise OSError(err.errno, err.strerror or str(err), str(path)) from err


def launched_environment(env: dict[str, str] | None = None) -> dict[str, str]:
    """The environment for a node this process starts: its own, ``env`` and ``LAUNCHER_ENV``."""
    return {**os.environ, **(env or {}), LAUNCHER_ENV: str(os.getpid())}


def end_with_launcher() -> None:
    """Ask Linux for SIGTERM when the launcher (``LAUNCHER_ENV``) dies; end now if it has
    already. Nothing where no launcher is named."""
    launcher = os.environ.get(LAUNCHER_ENV, "")
    if launcher.isdigit():
        end_with(int(launcher))


def end_with(parent: int) -> None:
    """SIGTERM to this process when ``parent`` (its parent's process id) dies, even by SIGKILL;
    at once if it has died already. Linux only (elsewhere nothing). Linux sends it when the
    *thread* that started this process ends: start it from a thread that lives as long as
    the parent."""
    if not sys.platform.startswith("linux"):
        return
    ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)
    if os.getppid() != parent:  # it died before the request was in place
        os.kill(os.getpid(), signal.SIGTERM)


def bound_orphan_cleanup() -> None:
    """If this node's launcher has died, end the process (SIGALRM's default action, which no
    hung call can hold off) ``ORPHAN_CLEANUP_S`` from now. rclpy's ``destroy_node`` can wait
    forever, holding the GIL, for a handle the signal's shutdown left in use (seen once in six
    SIGKILLed studies); with no launcher left to kill it, the node would spin on."""
    launcher = os.environ.get(LAUNCHER_ENV, "")
    if launcher.isdigit() and os.getppid() != int(launcher):
        signal.signal(signal.SIGALRM, signal.SIG_DFL)
        signal.alarm(ORPHAN_CLEANUP_S)


def launched_by(launcher: int) -> list[int]:
    """The living processes that ``launcher`` started as nodes (``LAUNCHER_ENV``); Linux only."""
    mark = f"{LAUNCHER_ENV}={launcher}".encode()
    found = []
    for proc in Path("/proc").glob("[0-9]*"):
        try:
            if mark in (proc / "environ").read_bytes().split(b"\0"):
                found.append(int(proc.name))
        except OSError:  # ended meanwhile, or not ours to read
            continue
    return found


def wait_for_orphans(launcher: int, timeout: float = ORPHAN_CLEANUP_S + 5.0) -> list[int]:
    """Wait until no node that a dead ``launcher`` started is alive (they end within
    ``ORPHAN_CLEANUP_S``); those still alive after ``timeout``."""
    deadline = time.monotonic() + timeout
    while (left := launched_by(launcher)) and time.monotonic() < deadline:
        time.sleep(0.2)
    return left


def process_started() -> float:
    """When this process started, on the ``time.monotonic`` clock (Linux: from
    ``/proc/self/stat``; elsewhere, now): a node's start-up deadline counts from it, so the
    interpreter's imports on a loaded machine count too."""
    try:
        fields = Path("/proc/self/stat").read_text().rsplit(")", 1)[1].split()
        started = int(fields[19]) / os.sysconf("SC_CLK_TCK")  # seconds after boot
        age = time.clock_gettime(time.CLOCK_BOOTTIME) - started
    except (OSError, ValueError, IndexError, AttributeError):
        return time.monotonic()
    return time.monotonic() - max(0.0, age)

