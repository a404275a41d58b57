"""Shared fixtures: an isolated DDS domain per test run, node processes that always end, an
in-test rclpy client node, and the suite's two tiers.

Tiers: a test that starts a process of the project (a node, a study, an interpreter, a build)
or talks DDS is a *graph* test, marked ``graph`` (by its module's ``pytestmark``, or by using the
``start_node``, ``client`` or ``recorded`` fixture); ``pytest -m "not graph"`` is the fast,
in-process loop. An unmarked test that starts such a process fails and says so, so the tier
cannot drift. A bag recorded once (``recorded``) serves every test that replays one.
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest


REPO = Path(__file__).resolve().parents[1]
# Before any test module imports numpy: the project's packages pin the numerical kernels
# (tissue_contract.runtime.blas), so tests compute with the kernels the nodes use.
import tissue_contract  # noqa: E402,F401

# Isolate this run's DDS traffic before rclpy is imported anywhere: a domain of its own and
# localhost-only discovery, so parallel test runs on one machine never talk to each other.
os.environ.setdefault("ROS_DOMAIN_ID", str(1 + os.getpid() % 100))
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"


GRAPH = "graph"
"""The marker of the tests that start processes or talk DDS (see the module's docstring)."""
GRAPH_FIXTURES = frozenset({"start_node", "client", "recorded"})
"""Fixtures that make a test a graph test by using them."""


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line(
        "markers", f"{GRAPH}: starts processes of the project or talks DDS (leave out with -m 'not {GRAPH}')")


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        if GRAPH_FIXTURES & set(getattr(item, "fixturenames", ())):
            item.add_marker(GRAPH)


def _starts_a_project_process(args) -> bool:
    """Whether a command line runs one of the project's executables, an interpreter or colcon."""
    argv = [args] if isinstance(args, (str, os.PathLike)) else list(args)
    program = Path(str(argv[0]).split()[0]).name if argv else ""
    return (program.startswith("tissue-") or program.startswith("python") or program == "colcon"
            or str(argv[0]) == sys.executable)


_RUNNING: list[pytest.Item] = []
"""The test being set up, run or torn down (its module fixtures included), if any."""


@pytest.hookimpl(wrapper=True)
def pytest_runtest_protocol(item: pytest.Item, nextitem: pytest.Item | None):
    _RUNNING[:] = [item]
    try:
        return (yield)
    finally:
        _RUNNING.clear()


class _InProcessOnly(subprocess.Popen):
    """subprocess.Popen for the suite: an unmarked test (or a fixture it sets up) that starts a
    process of the project fails, naming the marker."""

    def __init__(self, args, *rest, **kwargs) -> None:
        if (_RUNNING and _RUNNING[0].get_closest_marker(GRAPH) is None
                and _starts_a_project_process(args)):
            pytest.fail(f"{_RUNNING[0].nodeid} starts {args!r}: mark it pytest.mark.{GRAPH} "
                        "(tests/conftest.py, tiers)", pytrace=False)
        super().__init__(args, *rest, **kwargs)


subprocess.Popen = _InProcessOnly  # type: ignore[misc]


def executable(name: str) -> str:
    """A console entry point of this project, next to the running interpreter."""
    path = Path(sys.executable).parent / name
    if not path.exists():
        pytest.fail(f"{name} is not installed next to {sys.executable}; pip install -e src/...")
    return str(path)


class NodeProcess:
    """A node started as its own process, with its output in a log file."""

    def __init__(self, name: str, args: list[str], log_dir: Path,
                 env: dict[str, str] | None = None) -> None:
        self.name = name
        existing = len(list(log_dir.glob(f"{name}*.log")))
        self.log_path = log_dir / f"{name}-{existing}.log"  # one log per process
        self._log = open(self.log_path, "wb")
        self.proc = subprocess.Popen([executable(name), *args], stdout=self._log,
                                     stderr=subprocess.STDOUT, start_new_session=True,
                                     env={**os.environ, **(env or {})})

    def alive(self) -> bool:
        return self.proc.poll() is None

    def log(self) -> str:
        if not self._log.closed:
            self._log.flush()
        return self.log_path.read_text(errors="replace")

    def stop(self, sig: int = signal.SIGINT, timeout: float = 10.0) -> int:
        if self.proc.poll() is None:
            try:
                os.killpg(self.proc.pid, sig)
                self.proc.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait()
            except ProcessLookupError:
                pass
        self._log.close()
        return self.proc.returncode


@pytest.fixture
def start_node(tmp_path: Path) -> Iterator[Callable[..., NodeProcess]]:
    """Start node processes; every one is stopped when the test ends, pass or fail."""
    started: list[NodeProcess] = []

    def start(name: str, *args: str, env: dict[str, str] | None = None) -> NodeProcess:
        node = NodeProcess(name, list(args), tmp_path, env)
        started.append(node)
        return node

    yield start
    for node in reversed(started):
        node.stop()


RESEND_AFTER = 3.0
"""Seconds the test client waits for a parameter service's reply before asking again."""


class Client:
    """An rclpy node inside the test process, with helpers to spin until something happens."""

    def __init__(self) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor

        self.rclpy = rclpy
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node(f"test_client_{os.getpid()}", context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def spin_until(self, done: Callable[[], bool], timeout: float, what: str = "condition") -> None:
        deadline = time.monotonic() + timeout
        while not done():
            if time.monotonic() > deadline:
                raise AssertionError(f"timed out after {timeout:.0f}s waiting for {what}")
            self.executor.spin_once(timeout_sec=0.05)

    def spin_for(self, seconds: float) -> None:
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.05)

    def call(self, srv_type, name: str, timeout: float = 20.0):
        cli = self.node.create_client(srv_type, name)
        self.spin_until(lambda: cli.service_is_ready(), timeout, f"service {name}")
        future = cli.call_async(srv_type.Request())
        self.spin_until(future.done, timeout, f"response from {name}")
        return future.result()

    def set_parameter(self, node: str, name: str, value, timeout: float = 20.0):
        """Set one parameter of ``node`` through its parameter service; the SetParametersResult."""
        from rcl_interfaces.srv import SetParameters
        from rclpy.parameter import Parameter

        cli = self._parameter_client(SetParameters, f"{node}/set_parameters", timeout)
        request = SetParameters.Request(parameters=[Parameter(name, value=value).to_parameter_msg()])
        return self._idempotent_call(cli, request, timeout, f"{node}/set_parameters").results[0]

    def get_parameter(self, node: str, name: str, timeout: float = 20.0):
        """One parameter of ``node`` as a ParameterValue message."""
        from rcl_interfaces.srv import GetParameters

        cli = self._parameter_client(GetParameters, f"{node}/get_parameters", timeout)
        request = GetParameters.Request(names=[name])
        return self._idempotent_call(cli, request, timeout, f"{node}/get_parameters").values[0]

    def _idempotent_call(self, cli, request, timeout: float, what: str):
        """The reply to ``request``, sent again every RESEND_AFTER seconds until one comes.

        Fast DDS drops a reply when the server has not yet matched the client's reply reader
        (it waits 100 ms; a loaded machine's discovery can take longer), though
        ``service_is_ready`` already holds: the future then never completes. Only for requests
        that may be repeated (getting and setting a parameter to the same value)."""
        deadline = time.monotonic() + timeout
        while True:
            future = cli.call_async(request)
            wait = min(RESEND_AFTER, max(deadline - time.monotonic(), 0.0))
            try:
                self.spin_until(future.done, wait, what)
                return future.result()
            except AssertionError as err:
                cli.remove_pending_request(future)
                if time.monotonic() >= deadline:
                    raise AssertionError(f"timed out after {timeout:.0f}s waiting for {what}") from err

    def _parameter_client(self, srv_type, service: str, timeout: float):
        clients = self.__dict__.setdefault("_clients", {})
        if service not in clients:
            clients[service] = self.node.create_client(srv_type, service)
        self.spin_until(clients[service].service_is_ready, timeout, f"service {service}")
        return clients[service]

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        self.rclpy.try_shutdown(context=self.context)


@pytest.fixture
def client() -> Iterator[Client]:
    c = Client()
    yield c
    c.close()


@pytest.fixture(scope="session")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The bag of a 2-episode, 2-step ``naive`` run of ``tissue-graph``, recorded once for the
    tests that replay one (they only read it). Uses it: a graph test."""
    out = tmp_path_factory.mktemp("recorded") / "run"
    cmd = [executable("tissue-graph"), "--episodes", "2", "--steps", "2", "--method", "naive",
           "--output", str(out), "--quiet"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=180)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    return out / "bag"
