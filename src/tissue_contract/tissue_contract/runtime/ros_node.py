"""The node runner every node shares: parameter declaration, the executor
(``make_executor``), ``spin_node`` and ``run_node``.

It imports ``rclpy`` (``tissue_contract``'s ``__init__`` does not import it): it is ROS
plumbing, not contract, but every node package needs it, and here they share it without
importing the simulator. Names are in ``tissue_contract.topics``, QoS in ``tissue_contract.qos``,
messages in ``tissue_contract.codecs``.
"""
from __future__ import annotations

import os
import sys
from collections.abc import Callable
from typing import Any, NoReturn, TypeVar

import rclpy
import rclpy.logging
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.exceptions import ParameterException
from rclpy.context import Context
from rclpy.executors import Executor, ExternalShutdownException, SingleThreadedExecutor
from rclpy.experimental import EventsExecutor
from rclpy.node import Node

from . import blas
from .lifetime import INTERRUPTED, IO_ERROR, bound_orphan_cleanup, end_with_launcher

N = TypeVar("N", bound=Node)

EXECUTOR_ENV = "TISSUE_EXECUTOR"
"""Environment variable naming the executor every node spins with: ``events`` (default) or
``single_threaded``."""
EXECUTORS: dict[str, Callable[..., Executor]] = {"events": EventsExecutor,
                                                 "single_threaded": SingleThreadedExecutor}


def executor_class() -> Callable[..., Executor]:
    """The executor the project's nodes spin with: rclpy's ``EventsExecutor`` by default (it
    takes and dispatches in C++: the study's graph used 15-31% less CPU than with the
    single-threaded executor, with the same results; BENCHMARKS.md, "The study's time"), or the
    one ``TISSUE_EXECUTOR`` names (``single_threaded``: rclpy's default, e.g. to rule the
    executor out while debugging). ValueError for another name."""
    name = os.environ.get(EXECUTOR_ENV, "events")
    if name not in EXECUTORS:
        raise ValueError(f"{EXECUTOR_ENV}={name!r}: must be one of {', '.join(EXECUTORS)}")
    return EXECUTORS[name]


def make_executor(context: Context | None = None) -> Executor:
    """An executor of ``executor_class`` for ``context`` (default: the default context)."""
    return executor_class()(context=context)


def declare(node: Node, name: str, default: Any, description: str, *,
            read_only: bool = True) -> Any:
    """Declare a node parameter with its description and return its value.

    Nodes read their parameters once, at start-up, so they are read-only by default: setting
    one at run time is refused instead of "succeeding" and changing nothing. A parameter the
    node honours at run time (it registers a callback for it) passes ``read_only=False``.
    """
    descriptor = ParameterDescriptor(description=description, read_only=read_only)
    return node.declare_parameter(name, default, descriptor).value


class Interrupted(Exception):
    """The context was shut down (Ctrl-C, SIGTERM) while a node waited for something."""


STARTUP_ERRORS = (ValueError, FileNotFoundError, FileExistsError, ParameterException)
"""What a node's constructor raises for bad parameters or files: one FATAL line, exit 1."""
def spin_node(make_node: Callable[[], N], args: list[str] | None = None, *,
              name: str | None = None, run: Callable[[N], int] | None = None,
              executor: Callable[[], Executor] | None = None) -> NoReturn:
    """Run one node in its own process and exit with its status (``run_node``); always clean
    up."""
    # rclpy.init's own handlers turn SIGINT and SIGTERM into a context shutdown that wakes the
    # executor, so the spin ends and the finally block runs (files closed) even when idle.
    rclpy.init(args=args)
    end_with_launcher()
    try:
        code = run_node(make_node, name=name, run=run, executor=executor)
    finally:
        rclpy.try_shutdown()
    sys.exit(code)


def _log_kernels(node: Node) -> None:
    """One line at start-up: which numerical kernels this node computes with (``blas``)."""
    state = blas.state()
    log = node.get_logger()
    (log.info if state.pinned else log.warning)(f"numerical kernels: {state.summary()}")


def run_node(make_node: Callable[[], N], *, name: str | None = None,
             run: Callable[[N], int] | None = None,
             executor: Callable[[], Executor] | None = None) -> int:
    """Make one node in the initialised default context, drive it, destroy it; its status.

    Without ``run`` the node is spun until Ctrl-C, SIGTERM or shutdown (0: that is how a
    serving node ends). With ``run``, ``run(node)`` drives it and returns the status; a signal
    ends it with ``INTERRUPTED`` (130). ``executor``: makes the executor that spins it (default
    ``executor_class()``). A start-up error (``STARTUP_ERRORS`` from ``make_node``) is one FATAL log
    line of logger ``name`` (the node's name; default the factory's) and status 1, never a
    traceback. A failed write while it runs (``OSError``: a full disk) is one FATAL line and
    ``IO_ERROR``. Any other exception propagates while rclpy is still up.
    """
    node: N | None = None
    code = 0
    try:
        try:
            make_executor_of_node = executor or executor_class()  # a bad TISSUE_EXECUTOR: FATAL
            node = make_node()
        except STARTUP_ERRORS as err:
            logger = name or getattr(make_node, "__name__", "node")
            rclpy.logging.get_logger(logger).fatal(f"cannot start: {err}")
            code = 1
        else:
            _log_kernels(node)
            try:
                if run is None:
                    _spin(node, make_executor_of_node)
                else:
                    code = run(node)
            except OSError as err:
                code = _io_error(node, err)
    except (KeyboardInterrupt, ExternalShutdownException, Interrupted):
        code = 0 if run is None else INTERRUPTED
    except Exception:
        if rclpy.ok():
            raise
        code = 0 if run is None else INTERRUPTED  # a signal shut the context down in mid-call
    finally:
        if node is not None:
            bound_orphan_cleanup()
            try:
                node.destroy_node()  # closes the node's files: a full disk can fail it too
            except OSError as err:
                code = _io_error(node, err)
    return code


def _spin(node: Node, executor: Callable[[], Executor]) -> None:
    # Not rclpy.spin: its spin_once without a timeout can wait past a signal (rclpy's
    # EventsExecutor does: a Ctrl-C waited forever); a bounded wait sees the shutdown.
    spinner = executor()
    spinner.add_node(node)
    try:
        while rclpy.ok():
            spinner.spin_once(timeout_sec=0.1)
    finally:  # let go of the node before it is destroyed
        spinner.remove_node(node)
        spinner.shutdown(timeout_sec=1.0)


def _io_error(node: Node, err: OSError) -> int:
    where = f" {err.filename}" if err.filename else ""
    node.get_logger().fatal(f"cannot write{where}: {err.strerror or err}")
    return IO_ERROR
