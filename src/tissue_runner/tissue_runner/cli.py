"""The ``tissue-runner`` command: one run, or with ``--serve`` a session's runs in one process.

``tissue-runner --ros-args --params-file FILE`` runs one ``RunnerNode`` (its episodes, bag and
metrics) and exits with its status.

``tissue-runner --serve [--ros-args ...]`` reads one params file path per line on stdin and runs
each with a fresh ``RunnerNode`` (that file its own ROS arguments, besides the process's),
answering ``exit CODE`` on stdout when the run ends (``served``); log lines go to stderr. The
runs share the process's rclpy context and so its one DDS participant, which discovers the
simulator, estimator and planner once; a runner process per condition paid an interpreter and
its imports and that discovery every time. A new node's endpoints are still matched anew.
``session.Session`` serves its conditions so.
End of input ends the process (exit 0); Ctrl-C or SIGTERM ends the run in progress (answered
``exit 130``) and the process (exit 130).
"""
from __future__ import annotations

import os
import select
import sys
import time
import traceback
from functools import partial
from typing import TextIO

import rclpy

from tissue_contract.runtime import ros_node
from tissue_contract.runtime.lifetime import INTERRUPTED, end_with_launcher

from .node import NODE_NAME, RunnerNode
from .serve_protocol import SERVE_FLAG, reply_line


_POLL_S = 0.2
"""How often an idle served runner checks for a signal while it waits for input."""


def main(args: list[str] | None = None) -> None:
    argv = list(sys.argv if args is None else args)
    ros_start = argv.index("--ros-args") if "--ros-args" in argv else len(argv)
    if SERVE_FLAG in argv[1:ros_start]:
        argv.remove(SERVE_FLAG)
        sys.exit(serve(argv))
    ros_node.spin_node(RunnerNode, args, name=NODE_NAME, run=RunnerNode.run)


def serve(argv: list[str], requests: TextIO | None = None) -> int:
    """Run each params file read from ``requests`` (default stdin); see the module doc."""
    requests = sys.stdin if requests is None else requests
    replies = os.fdopen(os.dup(1), "w", buffering=1)
    os.dup2(2, 1)  # a stray print goes to the log, never into the replies
    rclpy.init(args=argv)
    end_with_launcher()
    interrupted = False
    try:
        while True:
            line = _next_line(requests)
            if line is None:  # end of input, or a signal while idle
                interrupted = not rclpy.ok()
                break
            if not line.strip():
                continue
            code = run_one(line.strip())
            replies.write(reply_line(code))
            if code == INTERRUPTED:
                interrupted = True
                break
    finally:
        rclpy.try_shutdown()
        replies.close()
    return INTERRUPTED if interrupted else 0


def _next_line(stream: TextIO) -> str | None:
    """The next line, or None at end of input or once a signal shut rclpy down."""
    while rclpy.ok():
        ready, _, _ = select.select([stream], [], [], _POLL_S)
        if ready:
            line = stream.readline()
            return line if line else None
    return None


def run_one(params_file: str) -> int:
    """One run with a fresh ``RunnerNode`` reading ``params_file``; its exit status, as the
    single-run command's (``ros_node.run_node``: 1 for a start-up error, 130 for a signal). An
    unexpected error is logged with its traceback and answered 1: the next run gets a fresh
    node."""
    make = partial(RunnerNode, cli_args=["--ros-args", "--params-file", params_file],
                   started_at=time.monotonic())
    try:
        return ros_node.run_node(make, name=NODE_NAME, run=RunnerNode.run)
    except Exception:  # noqa: BLE001 - reported, and the process serves the next run
        rclpy.logging.get_logger(NODE_NAME).error(f"run failed:\n{traceback.format_exc()}")
        return 1
