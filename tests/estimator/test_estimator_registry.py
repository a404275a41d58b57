"""The estimator registry: every method is one ``Registration`` named in the entry-point group
``tissue_estimator.methods``; every list of methods derives from it; a new estimator is one
module and one registration line (here: a plugin package with its own metadata); the node's
import path loads no training code."""
from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from importlib.metadata import entry_points
from pathlib import Path

import numpy as np
import pytest

from tissue_contract.observation import Observation
from tissue_estimator import registry
from tissue_estimator.interface import Registration, Trainer
from tissue_estimator.registry import (GROUP, default_model_path, fusing_methods, make_estimator,
                                       registration, trainable_methods)
from tissue_estimator.training.cli import main as train_main
from tissue_model.observation import observe
from tissue_model.scenarios import get_scenario, sample_states

BUILTIN = ("residual_mlp", "gaussian", "learned", "pca_map", "naive", "oracle")
"""The built-in methods in their order (the first is the node's default)."""

PLUGIN = '''
"""Two estimators of a plugin: one module, one entry-point line each."""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from tissue_contract.grid import COLS, REFERENCE, ROWS
from tissue_estimator.interface import (Estimate, NonFusing, Registration, Trainer,
                                        check_indices, model_file)
from tissue_estimator.safetensors_file import read_model_file, write_model_file
from tissue_model.scenarios import get_scenario, sample_states

FORMAT = "tiny_estimators.prior_mean/1"
_COVARIANCE = np.tile(np.float32([1e-2, 0.0, 1e-2]), (ROWS, COLS, 1))


class PriorMeanEstimator(NonFusing):
    """The mean of the states it was trained on, whatever is seen."""

    method = "prior_mean"
    needs_true_mesh = False

    def __init__(self, mean: np.ndarray) -> None:
        self.mean = mean

    def estimate_full(self, observation, true_mesh=None, prior=None) -> Estimate:
        check_indices(observation)
        return Estimate(self.mean.copy(), _COVARIANCE.copy())


class BlindEstimator(NonFusing):
    """The reference sheet, whatever is seen."""

    method = "blind"
    needs_true_mesh = False

    def estimate_full(self, observation, true_mesh=None, prior=None) -> Estimate:
        return Estimate(REFERENCE.copy(), _COVARIANCE.copy())


@dataclass(frozen=True)
class MeanConfig:
    scenario: str = "paper"
    seed: int = 0
    states: int = 20


@dataclass(frozen=True)
class MeanModel:
    mean: np.ndarray
    info: dict[str, Any] = field(default_factory=dict)

    def save(self, path) -> None:
        write_model_file(path, {"mean": self.mean}, {"format": FORMAT})


def train(config: MeanConfig, progress: bool, log) -> MeanModel:
    rng = np.random.default_rng(config.seed)
    states = sample_states(get_scenario(config.scenario), rng, config.states).states
    log(f"mean of {config.states} states")
    return MeanModel(states.mean(axis=0).astype(np.float32), {"states": config.states})


def _prior_mean(scenario: str, path: Path | None, settings) -> PriorMeanEstimator:
    tensors, _ = read_model_file(model_file(path, "prior_mean"), FORMAT)
    return PriorMeanEstimator(tensors["mean"])


TRAINER = Trainer(MeanConfig, train)
PRIOR_MEAN = Registration("prior_mean", _prior_mean, model_suffix="_prior_mean",
                          models_dir=Path(__file__).resolve().parent / "models",
                          trainer="tiny_estimators:TRAINER")
BLIND = Registration("blind", lambda scenario, path, settings: BlindEstimator())
'''


def _install(root: Path, package: str, module: str, entry_lines: list[str]) -> None:
    """A package and its installed metadata (``*.dist-info``: METADATA, entry_points.txt) in
    ``root``, as pip would leave them."""
    (root / package).mkdir(parents=True)
    (root / package / "__init__.py").write_text(module)
    dist = root / f"{package}-0.1.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {package}\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text(f"[{GROUP}]\n" + "\n".join(entry_lines) + "\n")


@pytest.fixture
def plugin_root(tmp_path, monkeypatch):
    """A directory put on sys.path for plugin packages; the registry reads the entry points
    again before and after the test."""
    root = tmp_path / "site"
    root.mkdir()
    monkeypatch.syspath_prepend(str(root))
    registry.clear_cache()
    yield root
    monkeypatch.undo()
    for name in ("tiny_estimators", "bad_estimators", "bare_estimators"):
        sys.modules.pop(name, None)
    registry.clear_cache()


def test_every_builtin_is_registered_through_the_entry_point_group():
    points = {point.name: point for point in entry_points(group=GROUP)}
    for method in BUILTIN:
        assert method in points, f"{method} is not in the entry-point group {GROUP}"
        assert points[method].dist.name.replace("-", "_") == "tissue_estimator"
        entry = points[method].load()
        assert isinstance(entry, Registration) and entry.name == method
    assert registry.METHODS[:len(BUILTIN)] == BUILTIN
    assert registry.METHODS[0] == "residual_mlp"  # the node's default


@pytest.mark.parametrize("method", BUILTIN)
def test_a_registration_says_what_its_estimator_is(method):
    entry = registration(method)
    estimator = make_estimator(method, "paper")
    assert estimator.method == method
    assert (estimator.needs_true_mesh, estimator.fuses) == (entry.needs_true_mesh, entry.fuses)
    path = entry.model_path("paper")
    assert path is None or path.is_file()


def test_the_lists_of_methods_derive_from_the_registry():
    assert registry.MODEL_SUFFIX == {"learned": "", "pca_map": "", "gaussian": "_gaussian",
                                     "naive": "_gaussian", "residual_mlp": "_residual_mlp"}
    assert fusing_methods() == ("residual_mlp", "gaussian")
    assert trainable_methods() == ("residual_mlp", "gaussian", "learned")
    for method in trainable_methods():
        trainer = registration(method).load_trainer()
        assert isinstance(trainer, Trainer) and hasattr(trainer.config_type(), "scenario")
    assert default_model_path("beyond_edge", "gaussian").name == "beyond_edge_gaussian.safetensors"
    assert registration("oracle").model_path("paper") is None
    with pytest.raises(ValueError, match="'oracle' reads no model file"):
        default_model_path("paper", "oracle")
    with pytest.raises(ValueError, match="unknown method 'kalman'; known: residual_mlp, gaussian"):
        make_estimator("kalman")
    with pytest.raises(ValueError, match="has nothing to train"):
        registration("pca_map").load_trainer()


def test_a_plugin_is_one_module_and_one_registration_line(plugin_root, monkeypatch, capsys):
    before = registry.METHODS
    registry.clear_cache()
    _install(plugin_root, "tiny_estimators", PLUGIN,
             ["prior_mean = tiny_estimators:PRIOR_MEAN", "blind = tiny_estimators:BLIND"])
    assert registry.METHODS[:len(BUILTIN)] == BUILTIN
    # plugins after the built-ins, by name (the installed example plugins among them)
    assert registry.METHODS == (*BUILTIN, *sorted({*before[len(BUILTIN):], "blind", "prior_mean"}))
    assert registry.builtin_methods() == BUILTIN
    assert fusing_methods() == ("residual_mlp", "gaussian")
    assert "prior_mean" in trainable_methods() and "blind" not in trainable_methods()
    # tissue-train fits it and writes the file its estimator reads by default.
    models = plugin_root / "tiny_estimators" / "models"
    models.mkdir()
    monkeypatch.chdir(models)
    train_main(["--model", "prior_mean", "--states", "7", "--no-progress"])
    assert '"states": 7' in capsys.readouterr().out
    assert default_model_path("paper", "prior_mean") == models / "paper_prior_mean.safetensors"
    assert default_model_path("paper", "prior_mean").is_file()
    estimator = make_estimator("prior_mean", "paper")
    state = sample_states(get_scenario("paper"), np.random.default_rng(3), 1).states[0]
    observation = observe(state, np.random.default_rng(4))
    expected = sample_states(get_scenario("paper"), np.random.default_rng(0), 7).states.mean(0)
    np.testing.assert_array_equal(estimator.estimate(observation), expected.astype(np.float32))
    blind = make_estimator("blind", "paper")
    assert blind.estimate_full(Observation(np.zeros(0, np.uint32),
                                           np.zeros((0, 2), np.float32))).mesh.shape == (30, 30, 2)


def test_a_plugin_registered_under_another_name_is_left_out_saying_why(plugin_root):
    _install(plugin_root, "bad_estimators",
             "from tissue_estimator.interface import Registration\n"
             "WRONG = Registration('right', lambda scenario, path, settings: None)\n",
             ["wrong = bad_estimators:WRONG"])
    with pytest.warns(RuntimeWarning, match="entry point wrong = bad_estimators:WRONG"):
        methods = registry.methods()
    assert "wrong" not in methods and "right" not in methods
    assert methods[:len(BUILTIN)] == BUILTIN  # the others are untouched
    assert "under another name" in registry.broken_methods()["wrong"]
    with pytest.raises(ValueError, match="'wrong' is registered but cannot be used: entry "
                                         "point wrong = bad_estimators:WRONG"):
        make_estimator("wrong")


BARE = '''
"""The smallest plugins: a factory (scenario) -> an object with estimate(observation) -> mesh."""
import numpy as np
from tissue_contract.grid import REFERENCE


class Reference:
    def __init__(self, scenario):
        self.scenario = scenario

    def estimate(self, observation):
        return REFERENCE.astype(np.float64)  # float64: the registry hands on float32


class Flat(Reference):
    def estimate(self, observation):
        return np.zeros((30, 30))


class Nan(Reference):
    def estimate(self, observation):
        mesh = REFERENCE.copy()
        mesh[3, 4, 0] = np.nan
        return mesh


class Raises(Reference):
    def estimate(self, observation):
        raise KeyError("lookup table")


def reference(scenario):
    return Reference(scenario)


def flat(scenario):
    return Flat(scenario)


def nan(scenario):
    return Nan(scenario)


def raises(scenario):
    return Raises(scenario)


NOT_A_FACTORY = 42
'''


def test_a_bare_factory_is_a_plugin_and_a_broken_one_says_what_is_wrong(plugin_root):
    _install(plugin_root, "bare_estimators", BARE,
             ["reference = bare_estimators:reference", "flat = bare_estimators:flat",
              "nan = bare_estimators:nan", "raises = bare_estimators:raises",
              "number = bare_estimators:NOT_A_FACTORY", "gone = no_such_module:make"])
    with pytest.warns(RuntimeWarning, match="estimator plugins left out"):
        methods = registry.methods()
    assert {"reference", "flat", "nan", "raises"} <= set(methods)
    broken = registry.broken_methods()
    assert "does not load: ModuleNotFoundError" in broken["gone"]
    assert "is a int, neither a Registration nor a factory" in broken["number"]
    observation = observe(sample_states(get_scenario("paper"), np.random.default_rng(3),
                                        1).states[0], np.random.default_rng(4))
    estimator = make_estimator("reference", "paper")
    assert (estimator.method, estimator.fuses, estimator.needs_true_mesh) == (
        "reference", False, False)
    full = estimator.estimate_full(observation)
    assert full.covariance is None and full.modes is None and full.mesh.dtype == np.float32
    with pytest.raises(ValueError, match=r"'flat': its mesh has shape \(30, 30\), not "
                                         r"\(30, 30, 2\)"):
        make_estimator("flat", "paper").estimate(observation)
    with pytest.raises(ValueError, match="'nan': its mesh has 1 NaN or inf value"):
        make_estimator("nan", "paper").estimate_full(observation)
    with pytest.raises(KeyError):  # the node logs it and drops the frame (test_estimator_node)
        make_estimator("raises", "paper").estimate(observation)

@pytest.mark.graph
def test_the_node_import_path_loads_no_training_code():
    code = textwrap.dedent("""
        import json, sys
        import tissue_estimator.estimator_node
        from tissue_estimator.registry import METHODS, make_estimator
        for method in METHODS:
            make_estimator(method, "paper")
        print(json.dumps(sorted(sys.modules)))
    """)
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    loaded = json.loads(proc.stdout.splitlines()[-1])
    assert [m for m in loaded if m.startswith("tissue_estimator.training")] == []
    assert [m for m in loaded if m == "torch" or m.startswith("torch.")] == []
