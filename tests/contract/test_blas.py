"""The same bits on every machine: estimates, plans, true states and exposures do not depend on
the BLAS kernels or thread count (tissue_contract.runtime.blas), checked in fresh processes."""
from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest
from threadpoolctl import threadpool_info, threadpool_limits

from conftest import REPO

from tissue_contract.runtime import blas

PROBE = REPO / "tests" / "fixtures" / "blas_probe.py"
EPISODES = 3
AVX2_MACHINE = {blas.OPT_OUT: "1", "OPENBLAS_CORETYPE": "Haswell",
                "NPY_DISABLE_CPU_FEATURES": " ".join(blas.NUMPY_DISABLED)}
"""What an AVX2-only machine computes with natively: its own kernels, forced on this one."""
_SETTINGS = ("OPENBLAS_CORETYPE", "NPY_DISABLE_CPU_FEATURES", "OPENBLAS_NUM_THREADS",
             "OMP_NUM_THREADS", blas.OPT_OUT)


def _probe(**env: str) -> dict:
    clean = {k: v for k, v in os.environ.items() if k not in _SETTINGS}
    proc = subprocess.run([sys.executable, str(PROBE), str(EPISODES)], env={**clean, **env},
                          capture_output=True, text=True, timeout=180)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout)


def _differences(a: dict, b: dict) -> list[str]:
    return [f"{key}: {part}" for key, parts in a["outputs"].items()
            for part, digest in parts.items() if b["outputs"][key][part] != digest]


@pytest.fixture(scope="module")
def pinned() -> dict:
    result = _probe(OPENBLAS_NUM_THREADS="1")
    if not result["kernels"]["pinned"]:
        pytest.skip(f"kernels cannot be pinned here: {result['kernels']['reason']}")
    return result


@pytest.mark.graph
def test_every_output_is_the_same_bits_under_other_kernels_and_thread_counts(pinned):
    # A user's AVX-512 settings and 4 threads: the pin overrides the kernels, the estimators
    # and planner their threads.
    overridden = _probe(OPENBLAS_CORETYPE="SkylakeX", OPENBLAS_NUM_THREADS="4", OMP_NUM_THREADS="4")
    assert overridden["kernels"]["pinned"]
    assert not _differences(pinned, overridden)
    # An AVX2-only machine's own kernels, with two threads: the numbers the pin gives anywhere.
    avx2 = _probe(**AVX2_MACHINE, OPENBLAS_NUM_THREADS="2")
    assert not avx2["kernels"]["pinned"] and avx2["kernels"]["openblas"] == ["Haswell", "Haswell"]
    assert not _differences(pinned, avx2)


def _has_avx512() -> bool:
    return "avx512f" in blas._cpu_flags()


@pytest.mark.graph
@pytest.mark.skipif(not _has_avx512(), reason="needs an AVX-512 CPU to run OpenBLAS's SkylakeX kernels")
def test_the_probe_sees_an_avx512_machines_own_kernels(pinned):
    """Without the pin, OpenBLAS's AVX-512 kernels change the bits: the probe can fail."""
    native = _probe(**{blas.OPT_OUT: "1", "OPENBLAS_CORETYPE": "SkylakeX"})
    assert native["kernels"] == {**native["kernels"], "pinned": False,
                                 "openblas": ["SkylakeX", "SkylakeX"]}
    changed = _differences(pinned, native)
    assert "paper/gaussian: covariance" in changed, changed


def test_estimators_and_planner_compute_on_one_blas_thread(monkeypatch):
    from tissue_estimator import belief
    from tissue_estimator.registry import make_estimator
    from tissue_model.observation import observe
    from tissue_model.scenarios import SCENARIOS, sample_states
    from tissue_planner import planner as planner_module

    seen: list[set[int]] = []

    def counting(function):
        def wrapper(*args, **kwargs):
            seen.append({lib["num_threads"] for lib in threadpool_info() if lib["user_api"] == "blas"})
            return function(*args, **kwargs)
        return wrapper

    monkeypatch.setattr(belief.Belief, "covariances_and_modes",
                        counting(belief.Belief.covariances_and_modes))
    # the samples' mode sums (a BLAS product), on the fast and the reference path alike
    monkeypatch.setattr(planner_module, "sample_meshes", counting(planner_module.sample_meshes))
    scenario = SCENARIOS["paper"]
    state = sample_states(scenario, np.random.default_rng(0), 1).states[0]
    observation = observe(state, np.random.default_rng(1))
    with threadpool_limits(2):
        estimate = make_estimator("gaussian", "paper").estimate_full(observation)
        planner_module.Planner(scenario.target).plan(estimate.mesh, estimate.covariance,
                                                     estimate.modes)
        after = {lib["num_threads"] for lib in threadpool_info() if lib["user_api"] == "blas"}
    assert len(seen) >= 2 and all(threads == {1} for threads in seen), seen
    assert after == {2}  # the caller's thread count is back


@pytest.mark.graph
def test_a_process_that_imported_numpy_first_says_it_is_not_pinned():
    code = ("import numpy, json; from tissue_contract.runtime import blas; "
            "print(json.dumps(blas.state().as_dict()))")
    # Kernels of the user's own choosing, which numpy loads before the pin could run: on an
    # AVX2-only machine OpenBLAS's own pick is already the pinned one (Haswell), and the process
    # would rightly read as pinned. Sandybridge runs on every x86-64 machine with AVX.
    env = {**{k: v for k, v in os.environ.items() if k not in _SETTINGS},
           "OPENBLAS_CORETYPE": "Sandybridge"}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                         timeout=60, check=True).stdout
    state = json.loads(out)
    if blas._pin_failure is not None and not blas._pin_failure.startswith("numpy"):
        pytest.skip(f"kernels cannot be pinned here: {blas._pin_failure}")
    assert not state["pinned"] and state["reason"] == "numpy was imported before the project's packages"
    assert "may differ" in blas.KernelState(**{**state, "openblas": ()}).summary()
