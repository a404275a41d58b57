"""The contract installs alone (issue 30): in a fresh virtual environment (no system site
packages, nothing of the project's .venv), `pip install -e src/tissue_contract`, as
docs/real-sensor.md says, gives a package that encodes and decodes every message a tracker
exchanges: an observation, a target, a mesh estimate (with covariance) and a pull, with its
runtime subpackage (the node runner, discovery, `tissue-doctor`). pip resolves the declared
dependencies (numpy, rclpy, common_interfaces) from the configured indexes; here they are local
wheel mirrors."""
from __future__ import annotations

import subprocess
import sys

import pytest

from conftest import REPO

pytestmark = pytest.mark.graph
"""Starts pip and interpreters: the graph tier (tests/conftest.py)."""

ROUND_TRIP = r"""
import numpy as np
from tissue_contract import grid, qos, topics
from tissue_contract.codecs import (decode_mesh, decode_mesh_covariance, decode_observation,
    decode_pull, decode_target, encode_mesh, encode_observation, encode_pull, encode_target,
    ns_to_stamp)
from tissue_contract.observation import Observation
from tissue_contract.target import Target

stamp = ns_to_stamp(1_000_000_123)
obs = Observation(np.array([0, 31, 899], np.uint32), np.array([[0, 0], [.03, .03], [1, 1]], np.float32))
back = decode_observation(encode_observation(obs, stamp, topics.FRAME_ID)).observation
assert (back.indices == obs.indices).all() and np.allclose(back.points, obs.points)
target = Target(0.35, 0.65, 0.96, 1.11)
assert decode_target(encode_target(target, stamp, topics.FRAME_ID)) == target
mesh = grid.REFERENCE.astype(np.float32)
cov = np.full((grid.ROWS, grid.COLS, 3), 1e-4, np.float32)
cov[..., 1] = 0.0
msg = encode_mesh(mesh, stamp, topics.FRAME_ID, cov)
assert np.array_equal(decode_mesh(msg), mesh) and np.allclose(decode_mesh_covariance(msg), cov)
grasp, release = np.array([0.5, 0.9]), np.array([0.5, 1.05])
g, r = decode_pull(encode_pull(grasp, release, stamp, topics.FRAME_ID))
assert np.allclose(g, grasp) and np.allclose(r, release)
assert qos.latched().depth == 1
# The runtime subpackage installs with it: the node runner, discovery, the doctor.
from tissue_contract.runtime import discovery, doctor, lifetime, ros_node, throttle
assert lifetime.INTERRUPTED == 130 and callable(ros_node.run_node) and callable(doctor.main)
assert discovery.MatchedPublisher and throttle.ThrottledWarnings
print("round trip ok")
"""


def test_the_contract_installs_alone_in_a_fresh_venv(tmp_path):
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, timeout=300)
    python = venv / "bin" / "python"
    install = subprocess.run([str(python), "-m", "pip", "install", "-q", "-e",
                              str(REPO / "src" / "tissue_contract")],
                             capture_output=True, text=True, timeout=900)
    assert install.returncode == 0, install.stdout[-3000:] + install.stderr[-3000:]
    # Only the contract of this project: no other package, not the project's .venv.
    listed = subprocess.run([str(python), "-m", "pip", "list", "--format=freeze"],
                            capture_output=True, text=True, check=True).stdout
    assert not [line for line in listed.splitlines()
                if line.startswith("tissue") and not line.startswith("tissue_contract")
                and not line.startswith("tissue-contract")], listed
    run = subprocess.run([str(python), "-c", ROUND_TRIP], capture_output=True, text=True,
                         timeout=120, cwd=tmp_path, env={"PATH": "/usr/bin:/bin"})
    assert run.returncode == 0 and "round trip ok" in run.stdout, run.stdout + run.stderr
    doctor = subprocess.run([str(venv / "bin" / "tissue-doctor"), "--help"], capture_output=True,
                            text=True, timeout=120, cwd=tmp_path, env={"PATH": "/usr/bin:/bin"})
    assert doctor.returncode == 0 and "--namespace" in doctor.stdout, doctor.stdout + doctor.stderr
