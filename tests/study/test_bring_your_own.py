"""Bring your own estimator (issue 21): a plugin registered only through an entry point of its
own package, and an outside node started by ``--estimator-command``, each run the study's 1-
and 2-step conditions and appear in the report's leaderboard; a broken plugin (an import error,
NaNs, an exception per call) and a broken outside command (it does not start, it dies, it
never answers) each fail their conditions with one line, and the study goes on. The real
``tissue-experiment`` process, real nodes, DDS; the plugin lives in a folder of the test's own."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import REPO
from tissue_record import params_file
from tissue_study import configure

pytestmark = pytest.mark.graph
"""Starts node processes or studies: the graph tier (tests/conftest.py)."""


EPISODES = 4
SCENARIO = "paper"

PLUGIN = '''
"""A user's estimators: the observed vertices where seen, the reference elsewhere (``seen``), and
three broken ones."""
import numpy as np
from tissue_contract.grid import REFERENCE


class Seen:
    def estimate(self, observation):
        mesh = REFERENCE.reshape(-1, 2).copy()
        mesh[observation.indices.astype(int)] = observation.points
        return mesh.reshape(30, 30, 2)


class Nans(Seen):
    def estimate(self, observation):
        return np.full((30, 30, 2), np.nan)


class Raises(Seen):
    def estimate(self, observation):
        raise RuntimeError("my solver diverged")


def seen(scenario):
    return Seen()


def nans(scenario):
    return Nans()


def raises(scenario):
    return Raises()
'''


def _install_plugin(root: Path) -> None:
    (root / "my_estimators").mkdir(parents=True)
    (root / "my_estimators" / "__init__.py").write_text(PLUGIN)
    dist = root / "my_estimators-0.1.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: my_estimators\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text(
        "[tissue_estimator.methods]\nseen = my_estimators:seen\nnans = my_estimators:nans\n"
        "raises = my_estimators:raises\ngone = my_estimators_not_installed:make\n")


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    root = tmp_path_factory.mktemp("byo")
    site = root / "site"
    _install_plugin(site)
    base = configure.load_params()  # a silent node fails fast: short timeouts
    run = params_file.node_params(base, params_file.RUNNER_NODE)
    run.update(startup_timeout=6.0, step_timeout=3.0, max_consecutive_failures=1)
    params_file.write_params(base, root / "graph.yaml")
    python = sys.executable
    outside = {
        "outside": f"{python} {REPO / 'examples' / 'outside_estimator_node.py'}",
        "nostart": str(root / "no_such_program"),
        "dies": f"{python} -c 'import sys; sys.exit(3)'",
        "silent": f"{python} -c 'import time; time.sleep(120)'",
    }
    cmd = [str(Path(python).parent / "tissue-experiment"), "--episodes", str(EPISODES),
           "--scenarios", SCENARIO, "--root", str(root), "--run", "run", "--params",
           str(root / "graph.yaml"), "--estimators", "seen", "nans", "raises", "gone"]
    for name, command in outside.items():
        cmd += ["--estimator-command", command, "--estimator-name", name]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(
        [str(site), *filter(None, [os.environ.get("PYTHONPATH")])])}
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600)
    run_dir = root / "run"
    return proc, run_dir, json.loads((run_dir / "experiment.json").read_text()), json.loads(
        (run_dir / "summary.json").read_text())


def test_a_plugin_and_an_outside_node_complete_their_conditions_and_lead(study):
    proc, run_dir, record, summary = study
    assert proc.returncode == 1, proc.stderr[-3000:]  # the broken ones failed, nothing crashed
    codes = record["exit_codes"]
    for method in ("oracle", "seen", "outside"):
        for steps in (1, 2):
            assert codes[f"{SCENARIO}/{method}_{steps}step"] == 0, (method, record.get("errors"))
    board = summary["scenarios"][SCENARIO]["leaderboard"]
    rows = {(r["method"], r["steps"]): r for r in board}
    for steps in (1, 2):
        assert rows[("seen", steps)]["kind"] == "plugin"
        assert rows[("outside", steps)]["kind"] == "outside node"
        assert rows[("oracle", steps)]["kind"] == "built-in"
        for method in ("seen", "outside"):
            row = rows[(method, steps)]
            assert row["n"] == EPISODES and row["recovery"] is not None
            assert row["rmse"] is not None and row["calibration"] is None  # no covariance
            assert row["estimate_ms"] is not None
            assert [t["b"] for t in row["tests"]] == [f"oracle_{steps}step"]
    # The outside node runs the example's IDW, the plugin the observed points on the reference:
    # their estimates differ, so their rows do.
    assert rows[("seen", 1)]["rmse"] != rows[("outside", 1)]["rmse"]
    # The targets judge the built-ins only: with none but the oracle, none is judged here.
    recovery = [t for t in summary["targets"] if "keeps >=" in t["target"]
                and "built-in" in t["target"]]
    assert recovery and all(t["met"] is None for t in recovery)
    report = (run_dir / "report.md").read_text()
    assert "### Leaderboard" in report and "| `outside` | outside node |" in report


@pytest.mark.parametrize("name, says", [
    ("nans", "estimator plugin 'nans' failed on a paper observation: EstimateError: method "
             "'nans': its mesh has 1800 NaN or inf value(s)"),
    ("raises", "estimator plugin 'raises' failed on a paper observation: RuntimeError: my "
               "solver diverged"),
    ("gone", "estimator plugin 'gone' does not load: entry point gone = "
             "my_estimators_not_installed:make (distribution my_estimators) does not load: "
             "ModuleNotFoundError"),
    ("nostart", "estimator command '{root}/no_such_program' did not start: "
                "FileNotFoundError"),
    ("dies", "estimator command {dies!r} exited with status 3 (its log: "),
    ("silent", "estimator command {silent!r} never answered: "),
])
def test_a_broken_plugin_or_command_fails_its_conditions_with_one_line(study, name, says):
    proc, run_dir, record, summary = study
    root = run_dir.parent
    python = sys.executable
    says = says.format(root=root, dies=f"{python} -c 'import sys; sys.exit(3)'",
                       silent=f"{python} -c 'import time; time.sleep(120)'")
    for steps in (1, 2):
        key = f"{SCENARIO}/{name}_{steps}step"
        assert record["exit_codes"][key] != 0
        line = record["errors"][key]
        assert "\n" not in line and line.startswith(says), line
    report = (run_dir / "report.md").read_text()
    assert f"- `{SCENARIO}/{name}_2step`: {says}" in report.replace("\n", "\n")


def test_the_outside_node_template_answers_every_valid_cloud_and_ends_on_sigint():
    """examples/outside_estimator_node.py, through its live check: one estimate per valid
    cloud with its stamp, the reference for a blind step, a malformed cloud dropped, exit 0
    on SIGINT."""
    env = {**os.environ, "CHECK_DOMAIN_ID": str(1 + (os.getpid() + 37) % 100)}
    proc = subprocess.run([sys.executable, str(REPO / "examples" / "check_outside_estimator.py")],
                          env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]


def test_the_example_plugins_are_installed_and_published_with_a_calibrated_covariance():
    """scripts/setup.sh installs examples/tissue_baselines: tps and idw are plugins (not
    built-ins) with a covariance that the checks accept."""
    import numpy as np

    from tissue_estimator import registry
    from tissue_model.observation import observe
    from tissue_model.scenarios import get_scenario, sample_states

    for method in ("tps", "idw"):
        assert method in registry.METHODS and not registry.is_builtin(method)
        state = sample_states(get_scenario("paper"), np.random.default_rng(5), 1).states[0]
        estimate = registry.make_estimator(method, "paper").estimate_full(
            observe(state, np.random.default_rng(6)))
        assert estimate.mesh.shape == (30, 30, 2) and estimate.covariance is not None
        assert float(np.sqrt(((estimate.mesh - state) ** 2).sum(-1).mean())) < 0.08


def test_an_outside_planner_plans_its_conditions(tmp_path):
    """``--planner-command`` in place of the built-in planner: the built-in planner's own
    executable started as an outside node (its parameters never set by the study: the paper's
    search is on its command line, as the study's condition has it) plans exactly what the
    built-in planner does on the same episodes."""
    from tissue_study.experiment.run import run_experiment
    from tissue_study.outside_nodes import OutsideNodes
    from tissue_study.study import Condition

    planner = (f"{Path(sys.executable).parent / 'tissue-planner'} --ros-args -p num_candidates:=200 "
               "-p num_samples:=16 -p top_k:=16")
    builtin, outside = Condition("naive", 2), Condition("naive", 2, planner="ours")
    record = run_experiment(tmp_path / "run", 3, 0, [SCENARIO], chosen=[builtin, outside],
                            outside=OutsideNodes(planners={"ours": planner}))
    assert record["exit_codes"] == {f"{SCENARIO}/naive_2step": 0,
                                    f"{SCENARIO}/naive_2step_planner-ours": 0}, record
    exposures = [[r["exposures"] for r in json.loads(
        (tmp_path / "run" / SCENARIO / c.name / "metrics.json").read_text())["episode_records"]]
        for c in (builtin, outside)]
    assert exposures[0] == exposures[1] and len(exposures[0]) == 3
    merged = (tmp_path / "run" / SCENARIO / outside.name / "params.yaml").read_text()
    assert "planner_node: ''" in merged  # the runner asked no planner node
