"""One line for a failed write (a full disk, any I/O error): the path, the error and what was
being written, the study's own or a runner's (from its FATAL line)."""
from __future__ import annotations

from pathlib import Path


def runner_io_line(log: Path, folder: Path, key: str) -> str:
    """The line for a runner that ended with ``IO_ERROR``, from its FATAL line in ``log``
    (``cannot write PATH: REASON``)."""
    what = f"{key}'s bag or metrics (the runner's log: {log})"
    try:
        lines = log.read_text(errors="replace").splitlines()
    except OSError:
        lines = []
    for line in lines:
        _, found, failure = line.partition("cannot write ")
        if found and failure.startswith(str(folder)):
            path, _, reason = failure.rpartition(": ")
            return f"{path}: {reason}, while writing {what}"
    return f"{folder}: a failed write, while writing {what}"


def io_line(err: OSError, path: Path, what: str) -> str:
    """One line for a failed write: the path, the error, what was being written."""
    return f"{err.filename or path}: {err.strerror or err}, while writing {what}"
