"""The study's definition and the graph's parameter handling, and that the runner package's
modules import downward only."""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

from conftest import REPO

from tissue_record.params_file import ESTIMATOR_NODE, PLANNER_NODE, RUNNER_NODE, SIM_NODE, node_value
from tissue_estimator.registry import METHODS
from tissue_model.scenarios import SCENARIOS
from tissue_planner.planner import PlannerConfig
from tissue_record import layout, params_file
from tissue_study import configure, study
from tissue_study.study import Condition


def test_conditions_are_typed_values_whose_names_read_back():
    names = study.condition_names()
    assert len(names) == len(set(names)) == (
        len(METHODS) * len(study.STEP_COUNTS) + len(study.FUSING_METHODS)
        + (len(study.STUDY_OBJECTIVES) - 1) * len(study.OBJECTIVE_STEPS) + len(study.fault_conditions())
        + len(study.search_conditions()) + 1 + len(study.BUDGETS)  # + the search's 2-step oracle
        + len(study.frame_conditions()))
    # More frames per observation: BEST_METHOD at every step count and K, on the first episodes.
    assert [b for _, b in study.frame_conditions()] == [
        Condition(study.BEST_METHOD, s, frames=k) for k in study.FRAME_COUNTS
        for s in study.STEP_COUNTS]
    assert study.condition_named("residual_mlp_1step_frames-16") == Condition(
        "residual_mlp", 1, frames=16)
    assert study.longer_twin(Condition("residual_mlp", 1, frames=4), study.conditions()) == \
        Condition("residual_mlp", 2, frames=4)
    assert study.condition_episodes(Condition("residual_mlp", 2, frames=4), 200) == study.FRAME_EPISODES
    assert study.condition_episodes(Condition("residual_mlp", 2), 200) == 200
    assert study.condition_episodes(Condition("residual_mlp", 2, frames=4), 10) == 10
    assert study.condition_named("gaussian_2step_fuse-off") == Condition("gaussian", 2, fuse="off")
    assert study.condition_named("residual_mlp_1step_objective-mean") == Condition(
        "residual_mlp", 1, objective="mean")
    assert study.fusion_conditions() == [(Condition(m, 2), Condition(m, 2, fuse="off"))
                                         for m in study.METHOD_ORDER if m in study.FUSING_METHODS]
    # The default objective is the main condition's; only the other one is a condition of its own.
    assert study.DEFAULT_OBJECTIVE == "expected"
    assert study.objective_conditions() == [
        (study.main_condition(study.BEST_METHOD, s), Condition(study.BEST_METHOD, s, objective="mean"))
        for s in study.OBJECTIVE_STEPS]
    assert {a.method for pair in study.objective_conditions() for a in pair} == {study.BEST_METHOD}
    # Faults: the clean main condition, then the faulty sensor with the screen on, then off.
    clean, faulty = study.fault_conditions()[0]
    assert clean == study.main_condition(study.BEST_METHOD, 2) and faulty == study.fault_conditions()[1][0]
    assert study.fault_conditions()[1][1].name == "residual_mlp_2step_sensor-faulty_robust-off"
    assert study.BEST_METHOD in METHODS and set(study.FUSING_METHODS) <= set(METHODS)
    for c in study.conditions():
        assert study.condition_named(c.name) == c
    assert study.condition_named("pca_map_2step") == Condition("pca_map", 2, 200)
    assert study.condition_named("oracle_1step_2000cand") == Condition("oracle", 1, 2000)
    # The larger search: BEST_METHOD at 1000 x 32 x 32 against its main condition, and the
    # oracle with its candidates at both step counts (the one-step one read off the two-step).
    assert study.search_conditions() == [
        (study.main_condition(study.BEST_METHOD, s), Condition(study.BEST_METHOD, s, 1000, samples=32))
        for s in study.STEP_COUNTS]
    assert study.condition_named("residual_mlp_2step_1000cand_samples-32") == Condition(
        "residual_mlp", 2, 1000, samples=32)
    assert study.same_budget_oracle(Condition("residual_mlp", 2, 1000, samples=32)) == Condition(
        "oracle", 2, 1000) == study.condition_named("oracle_2step_1000cand")
    assert study.longer_twin(Condition("oracle", 1, 1000), study.conditions()) == Condition(
        "oracle", 2, 1000)
    assert study.condition_named("pca_map") is None and study.condition_named("bogus_1step") is None
    assert Condition("learned", 1, fuse="kalman").name == "learned_1step_fuse-kalman"
    assert Condition("learned", 1, fuse="kalman") != Condition("learned", 1)
    # One list of methods and scenarios: the estimator's and the simulator's.
    assert sorted(study.METHOD_ORDER) == sorted(METHODS) and study.METHOD_ORDER[0] == "oracle"
    assert study.SCENARIO_ORDER == tuple(SCENARIOS)
    assert [c.num_candidates for c in study.budget_conditions()] == [200, *study.BUDGETS]


def test_condition_params_set_each_node_and_leave_the_base_alone():
    base = configure.load_params()
    merged = configure.condition_params(base, "beyond_edge", 7, 3, Condition("pca_map", 2, 500))
    assert node_value(merged, ESTIMATOR_NODE, "method") == "pca_map"
    assert node_value(merged, PLANNER_NODE, "num_candidates") == 500
    run = merged[RUNNER_NODE]["ros__parameters"]
    assert (run["episodes"], run["steps"], run["seed"], run["scenario"], run["progress"]) == \
        (3, 2, 7, "beyond_edge", False)
    assert base == configure.load_params()  # the input is untouched
    unchanged = configure.with_overrides(base)
    assert unchanged == base and unchanged is not base


def test_a_conditions_fuse_and_objective_go_into_the_estimator_and_planner_blocks():
    base = configure.load_params()
    fused = configure.condition_params(base, "paper", 0, 3, Condition("gaussian", 2))
    assert node_value(fused, ESTIMATOR_NODE, configure.FUSE_PARAMETER) is None  # node's
    assert node_value(fused, PLANNER_NODE, configure.OBJECTIVE_PARAMETER) is None
    off = configure.condition_params(base, "paper", 0, 3, Condition("gaussian", 2, fuse="off"))
    assert node_value(off, ESTIMATOR_NODE, configure.FUSE_PARAMETER) is False
    on = configure.condition_params(base, "paper", 0, 3, Condition("gaussian", 2, fuse="on"))
    assert node_value(on, ESTIMATOR_NODE, configure.FUSE_PARAMETER) is True
    mean = configure.condition_params(base, "paper", 0, 3, Condition("naive", 1, objective="mean"))
    assert node_value(mean, PLANNER_NODE, configure.OBJECTIVE_PARAMETER) == "mean"
    # The paper's search, set explicitly: the planner node's own default is the larger one.
    assert [node_value(mean, PLANNER_NODE, n) for n in ("num_candidates", "num_samples",
                                                                "top_k")] == [200, 16, 16]
    assert PlannerConfig().num_samples != study.STUDY_SAMPLES
    assert Condition("naive", 1).search_samples == study.STUDY_SAMPLES
    assert Condition("gaussian", 2, 1000, samples=32).search_samples == 32
    larger = configure.condition_params(base, "paper", 0, 3, Condition("gaussian", 2, 1000, samples=32))
    assert [node_value(larger, PLANNER_NODE, n) for n in ("num_candidates", "num_samples",
                                                                  "top_k")] == [1000, 32, 32]
    with pytest.raises(ValueError, match="fuse must be"):
        configure.condition_params(base, "paper", 0, 3, Condition("gaussian", 2, fuse="kalman"))
    faulty = configure.condition_params(base, "paper", 0, 3, Condition(
        "gaussian", 2, sensor=study.FAULTY, robust=study.ROBUST_OFF))
    for name, value in study.SENSOR_FAULTS[study.FAULTY].items():
        assert node_value(faulty, SIM_NODE, name) == value
    assert node_value(faulty, ESTIMATOR_NODE, configure.ROBUST_PARAMETER) is False
    assert node_value(fused, SIM_NODE, "outlier_share") is None  # clean: the node's 0
    with pytest.raises(ValueError, match="sensor must be"):
        configure.condition_params(base, "paper", 0, 3, Condition("gaussian", 2, sensor="foggy"))


@pytest.mark.parametrize("method", METHODS)
def test_the_studys_fusing_methods_are_the_estimators_that_fuse(method: str):
    from tissue_estimator.registry import make_estimator, registration

    path = registration(method).model_path("paper")
    if path is not None and not path.exists():
        pytest.skip(f"no shipped model for {method} in this tree")
    assert make_estimator(method, "paper").fuses == (method in study.FUSING_METHODS)


def test_run_params_read_what_the_graph_wrote(tmp_path: Path):
    base = configure.with_overrides(configure.load_params(), steps=2, seed=3)
    base[SIM_NODE]["ros__parameters"]["grasp_tolerance"] = 0.08
    params_file.write_params(configure.consistent(base, tmp_path), tmp_path / layout.PARAMS_FILE)
    read = params_file.run_params(tmp_path)
    assert node_value(read, SIM_NODE, "grasp_tolerance") == 0.08
    assert node_value(read, SIM_NODE, "seed") == 3  # the runner's, shared
    assert node_value(read, SIM_NODE, "pulls_per_episode") is None  # the runner sets it
    assert node_value(read, SIM_NODE, "missing", "default") == "default"
    assert params_file.run_params(tmp_path / "nowhere") == {}
    (tmp_path / "bad.yaml").write_text("- a list\n- of nodes\n")
    with pytest.raises(ValueError, match="one block per node"):
        configure.load_params(tmp_path / "bad.yaml")
    (tmp_path / "broken.yaml").write_text("a: [\n")
    with pytest.raises(ValueError, match="not YAML"):
        configure.load_params(tmp_path / "broken.yaml")


def _imports(path: Path, package: str) -> set[str]:
    """The project modules a module imports (absolute names; relative imports resolved)."""
    # The module's dotted name; a package's __init__ resolves relative imports inside itself.
    parts = list(path.relative_to(REPO / "src" / package).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts[-1] = "x"
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            base = ".".join(parts[:-node.level]) if node.level else ""
            name = f"{base}.{node.module}" if base and node.module else (node.module or base)
            out |= {name} | {f"{name}.{a.name}" for a in node.names}
        elif isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
    return {m for m in out if m.startswith("tissue_")}


def test_project_imports_have_no_cycles():
    modules: dict[str, set[str]] = {}
    for package in ("tissue_contract", "tissue_model", "tissue_sim", "tissue_estimator",
                    "tissue_planner", "tissue_record", "tissue_runner", "tissue_study", "tissue_gym"):
        for path in (REPO / "src" / package / package).rglob("*.py"):
            name = ".".join(path.relative_to(REPO / "src" / package).with_suffix("").parts)
            modules[name.removesuffix(".__init__")] = _imports(path, package)
    graph = {m: {d for d in deps if d in modules and d != m} for m, deps in modules.items()}
    # A package's __init__ re-exporting its modules is not a cycle through them.
    graph = {m: {d for d in deps if not m.startswith(d + ".")} for m, deps in graph.items()}
    state: dict[str, int] = {}

    def visit(m: str, path: list[str]) -> None:
        state[m] = 1
        for d in graph[m]:
            assert state.get(d) != 1, "import cycle: " + " -> ".join(path + [m, d])
            if d not in state:
                visit(d, path + [m])
        state[m] = 2

    for m in graph:
        if m not in state:
            visit(m, [])
    # Inside tissue_study: its top-level modules import no subpackage, the report neither the
    # launchers nor the experiment; the experiment may import everything.
    subpackages = ("tissue_study.graphs", "tissue_study.report", "tissue_study.experiment")
    top = [m for m in graph if m.count(".") == 1 and m.startswith("tissue_study.")
           and m not in subpackages]
    assert "tissue_study.study" in top and "tissue_study.configure" in top
    for m in top:
        assert not any(d.startswith(subpackages) for d in graph[m]), (m, graph[m])
    report_modules = [m for m in graph if m.startswith("tissue_study.report")]
    assert len(report_modules) > 5
    for m in report_modules:
        assert not any(d.startswith(("tissue_study.graphs", "tissue_study.experiment"))
                       for d in graph[m]), (m, graph[m])
    assert not any(d.startswith("tissue_study") for d in graph["tissue_study.study"]
                   if d != "tissue_study")
    # The report by layer (its __init__'s docstring, docs/architecture.md): load -> compute ->
    # render; each module imports only the report modules listed for it.
    report_layers = {
        "fmt": set(), "schema": set(), "load": set(),
        "stats": {"load", "schema"},
        "paper": {"fmt", "stats", "load", "schema"},
        "effects": {"stats", "load", "paper", "schema"},
        "leaderboard": {"stats", "effects", "load", "schema"},
        "summary": {"fmt", "stats", "effects", "leaderboard", "load", "paper", "schema"},
        "sections": {"fmt", "stats", "effects", "schema"},
        "text": {"fmt", "stats", "paper", "schema", "sections", "summary"},
        "plots": {"load", "schema", "stats"},
        "sweep": {"fmt", "stats", "load", "plots"},
    }
    inside = {m.removeprefix("tissue_study.report.") for m in report_modules
              if m.count(".") == 2 and not m.endswith("__main__")}
    assert inside == set(report_layers) and len(inside) <= 12, sorted(inside)
    for name, allowed in report_layers.items():
        used = {d.split(".")[2] for d in graph[f"tissue_study.report.{name}"]
                if d.startswith("tissue_study.report.")}
        assert used <= allowed, (name, sorted(used - allowed))


def test_a_bad_params_file_is_one_error_line(tmp_path: Path, capsys: pytest.CaptureFixture):
    from tissue_study.experiment import cli as experiment
    from tissue_study.graphs import graph

    (tmp_path / "bad.yaml").write_text("- not\n- node blocks\n")
    for main in (experiment.main, graph.main):
        with pytest.raises(SystemExit) as stop:
            main(["--params", str(tmp_path / "bad.yaml"), "--root" if main is experiment.main
                  else "--output", str(tmp_path / "out")])
        assert stop.value.code == 2
        assert "bad.yaml: expected one block per node" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_choosing_estimators_keeps_the_oracle_and_the_best_estimators_extras():
    chosen = study.conditions(["naive"])
    assert [c.name for c in chosen] == ["oracle_1step", "naive_1step", "oracle_2step",
                                        "naive_2step"]
    best = {c.name for c in study.conditions([study.BEST_METHOD])}
    assert {c.name for c in study.search_conditions()[0]} <= best
    assert "oracle_1step_2000cand" not in best  # the oracle budgets come with the whole study
    outside = [Condition("mine", 1), Condition("mine", 2)]
    assert study.conditions(["naive"], outside) == chosen + outside  # after the main ones
    fused = study.conditions(["gaussian"], outside)
    assert fused[4:] == [*outside, Condition("gaussian", 2, fuse="off")]
    # a run folder's condition from its name and its runner's record
    assert study.condition_of_run("mine_2step", "mine", 2, 200) == Condition("mine", 2)
    assert study.condition_of_run("residual_mlp_1step_planner-ours", "residual_mlp", 1, 200) \
        == Condition("residual_mlp", 1, planner="ours")
    assert study.condition_of_run("mine_2step_odd", "mine", 2, 200) is None
    assert study.study_order(["zeta", "naive", "oracle", "learned"]) == (
        "oracle", "learned", "naive", "zeta")
