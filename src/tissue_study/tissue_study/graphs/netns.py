"""Two "hosts" on one Linux machine: a pair of network namespaces joined by a veth pair.

Used by the two-host test and bench (and usable by hand, as root) to run part of the graph
on each side of a real network link whose byte counters show what crossed it. No rclpy.

Each namespace has only ``lo`` and its end of the veth, with an address of its own, so DDS
traffic between the two sides can only go over the veth, unless a transport bypasses the
network: Fast DDS's shared-memory transport would, since ``/dev/shm`` is shared by every
namespace of the machine. It does not here: Fast DDS decides that a remote participant runs
on its own host from a hash of the network interfaces' addresses (Fast DDS docs, "Leveraging
Fast DDS SHM in Docker deployments"), and these differ between the two namespaces, so it
uses UDP, as between two real hosts. Measured, not assumed: the test asserts that the veth
carried at least the bytes of the messages that must cross it.
"""
from __future__ import annotations

import json
import os
import secrets
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path


SUBNET = "10.231.0"
"""The /24 the two namespaces' veth ends are numbered in (.1 and .2); private to the pair,
so it cannot clash with the machine's own networks or another pair's."""


class NetnsUnavailable(RuntimeError):
    """This machine (or user) cannot create network namespaces."""


def _ip(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], capture_output=True, text=True, timeout=10)


@dataclass
class Host:
    """One side of the pair: its namespace, its veth end and that end's address."""

    netns: str
    veth: str
    address: str

    def prefix(self) -> list[str]:
        """Prepend to a command to run it inside this namespace."""
        return ["ip", "netns", "exec", self.netns]

    def counters(self) -> dict[str, int]:
        """Bytes and packets its veth end has sent and received so far."""
        proc = _ip("-n", self.netns, "-j", "-s", "link", "show", "dev", self.veth)
        if proc.returncode != 0:
            raise RuntimeError(f"ip -s link in {self.netns}: {proc.stderr.strip()}")
        stats = json.loads(proc.stdout)[0]["stats64"]
        return {"tx_bytes": stats["tx"]["bytes"], "rx_bytes": stats["rx"]["bytes"],
                "tx_packets": stats["tx"]["packets"], "rx_packets": stats["rx"]["packets"]}


@dataclass
class HostPair:
    """Two namespaces joined by a veth pair; a context manager that always removes them."""

    a: Host
    b: Host
    _made: list[str] = field(default_factory=list)

    @classmethod
    def create(cls, tag: str | None = None) -> HostPair:
        """Make the pair; ``NetnsUnavailable`` (nothing left behind) where it cannot be made.

        Names carry a random tag, so parallel runs never share or remove another's pair.
        """
        tag = tag or secrets.token_hex(3)
        pair = cls(Host(f"tissue-a-{tag}", f"tva{tag}", f"{SUBNET}.1"),
                   Host(f"tissue-b-{tag}", f"tvb{tag}", f"{SUBNET}.2"))
        if shutil.which("ip") is None:
            raise NetnsUnavailable("the `ip` command (iproute2) is not installed")
        if os.geteuid() != 0:
            raise NetnsUnavailable("creating network namespaces needs root")
        try:
            pair._setup()
        except NetnsUnavailable:
            pair.close()
            raise
        return pair

    def _run(self, *args: str) -> None:
        proc = _ip(*args)
        if proc.returncode != 0:
            raise NetnsUnavailable(f"`ip {' '.join(args)}` failed: {proc.stderr.strip()}")

    def _setup(self) -> None:
        for host in (self.a, self.b):
            self._run("netns", "add", host.netns)
            self._made.append(host.netns)
        # Created straight inside the namespaces: the names never appear in the root one.
        self._run("link", "add", self.a.veth, "netns", self.a.netns, "type", "veth",
                  "peer", "name", self.b.veth, "netns", self.b.netns)
        for host in (self.a, self.b):
            self._run("-n", host.netns, "addr", "add", f"{host.address}/24", "dev", host.veth)
            self._run("-n", host.netns, "link", "set", "dev", host.veth, "up")
            self._run("-n", host.netns, "link", "set", "dev", "lo", "up")

    def close(self) -> None:
        """Remove both namespaces (the veth pair goes with them). Safe to call twice.

        A process still running inside one (a node whose parent was killed) is killed by its
        id first: deleting a namespace does not end its processes.
        """
        while self._made:
            netns = self._made.pop()
            for pid in _ip("netns", "pids", netns).stdout.split():
                try:
                    os.kill(int(pid), signal.SIGKILL)
                except (ProcessLookupError, ValueError):
                    pass
            _ip("netns", "del", netns)

    def __enter__(self) -> HostPair:
        return self

    def __exit__(self, *_: object) -> None:
        self.close()


def host_env(peer: Host, domain_id: int | str, transports: str | None = None) -> dict[str, str]:
    """The environment a graph's nodes on one host need to find the other host's nodes.

    ``ROS_STATIC_PEERS`` names the other side's address (unicast discovery, for networks
    without multicast); the ``SUBNET`` range lets discovery leave the machine at all
    (``LOCALHOST`` keeps it on ``lo``). ``transports`` sets ``FASTDDS_BUILTIN_TRANSPORTS``
    (e.g. ``UDPv4``: no shared memory even where Fast DDS takes both sides for one host);
    None leaves Fast DDS's default (shared memory and UDPv4).
    """
    env = {"ROS_DOMAIN_ID": str(domain_id), "ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET",
           "ROS_STATIC_PEERS": peer.address}
    if transports:
        env["FASTDDS_BUILTIN_TRANSPORTS"] = transports
    return env

ROBOT_ROLES = ("sim", "runner")
"""What runs on the robot's host: the simulator (or the real sensor and arm) and the runner."""
REMOTE_ROLES = ("estimator", "planner")
"""What runs on the other host: the estimator and the planner."""
RUNNER_DELAY = 0.0
"""Seconds between starting the serving nodes and starting the runner (see graph_on_two_hosts)."""


def _tissue_graph() -> str:
    return str(Path(sys.executable).parent / "tissue-graph")


def _stop(proc: subprocess.Popen, timeout: float = 20.0) -> None:
    # SIGINT: tissue-graph stops its nodes (the runner first) before it exits.
    if proc.poll() is None:
        try:
            os.kill(proc.pid, signal.SIGINT)
            proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        except ProcessLookupError:
            pass


def graph_on_two_hosts(pair: HostPair, params_file: Path, output: Path, *, domain_id: int | str,
                       timeout: float = 120.0, poll: Callable[[], None] | None = None,
                       transports: str | None = None, runner_delay: float = RUNNER_DELAY,
                       runner_on_robot: bool = True) -> int:
    """Run one graph split over the pair, as a user would on two hosts: ``tissue-graph
    --roles estimator planner`` in ``pair.b``, ``--roles sim`` in ``pair.a``, and
    ``runner_delay`` seconds later ``--roles runner`` in ``pair.a`` (run folder ``output``),
    or in ``pair.b`` when not ``runner_on_robot``. Returns the runner's exit code (124 on
    timeout).

    The runner starts last. The first messages between simulator, estimator and planner are
    lost where those nodes have not yet matched each other (a first episode lost in about one
    run in five under load when all four started together, before the runner's warm-up
    episode, which now retries until the whole loop answers; so no delay is needed).

    ``poll`` is called about every 20 ms while the runner runs (e.g. to sample counters);
    ``transports``: see ``host_env``. Each ``tissue-graph`` writes its params and log into
    its own folder: ``output`` (runner), ``output/sim``, ``output/remote``.
    """
    output.mkdir(parents=True, exist_ok=True)
    procs: list[subprocess.Popen] = []
    logs = []

    def start(host: Host, peer: Host, roles: Sequence[str], folder: Path) -> subprocess.Popen:
        folder.mkdir(exist_ok=True)
        log = open(folder / "graph.log", "wb")
        logs.append(log)
        cmd = [*host.prefix(), _tissue_graph(), "--params", str(params_file),
               "--output", str(folder), "--roles", *roles]
        env = {**os.environ, **host_env(peer, domain_id, transports)}
        procs.append(subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=env))
        return procs[-1]

    try:
        start(pair.b, pair.a, REMOTE_ROLES, output / "remote")
        start(pair.a, pair.b, [r for r in ROBOT_ROLES if r != "runner"], output / "sim")
        time.sleep(runner_delay)
        here, there = (pair.a, pair.b) if runner_on_robot else (pair.b, pair.a)
        runner = start(here, there, ["runner"], output)
        deadline = time.monotonic() + timeout
        while runner.poll() is None:
            if time.monotonic() > deadline:
                return 124
            if poll is not None:
                poll()
            time.sleep(0.02)
        return runner.returncode
    finally:
        for proc in reversed(procs):
            _stop(proc)
        for log in logs:
            log.close()
