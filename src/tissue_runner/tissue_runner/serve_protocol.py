"""The line protocol between a session (``session.Session``) and the runner it keeps
(``tissue-runner --serve``, ``runner_cli.serve``): a request is one params file path per line on
the runner's stdin; the answer, when that run ends, is ``exit CODE`` on its stdout. No ROS."""
from __future__ import annotations


SERVE_FLAG = "--serve"
"""``tissue-runner``'s option (before ``--ros-args``) for serving runs from stdin."""
_REPLY = "exit"


def reply_line(code: int) -> str:
    return f"{_REPLY} {int(code)}\n"


def parse_reply(line: str) -> int | None:
    """The exit code of a reply line; None for any other line."""
    word, _, code = line.strip().partition(" ")
    if word != _REPLY:
        return None
    try:
        return int(code)
    except ValueError:
        return None
