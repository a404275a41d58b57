"""One name, one meaning (issue 29): no module-level class, function or constant of the
packages is defined in two modules, except the names each module of one kind defines for
itself, with the same role in each."""
from __future__ import annotations

import ast
from collections import defaultdict

from conftest import REPO

SRC = REPO / "src"

PER_MODULE_ROLES = {
    "main": "a command's entry point",
    "NODE_NAME": "a node module's node name",
    # A model format's module (residual_mlp, learned_mlp, gaussian_prior): its own layout.
    "FORMAT": "the format name a model file records",
    "REGISTRATION": "an estimator module's registry entry",
    "CHANNELS": "a network's per-vertex input channels",
    "VERTEX_FEATURES": "a network's per-vertex inputs in all",
    "LAYERS": "a network's layer names in its file",
    "encode_batch": "a network's inputs for a batch of observations",
    "input_scale": "a network's input scale from its prior",
    "num_inputs": "a network's input width",
    # A trainer module (tissue_estimator.training.*): its registry entry and seed streams.
    "TRAINER": "a trainer module's registry entry",
    "STREAM_CALIBRATION": "a trainer's seed stream",
    "STREAM_OBSERVATIONS": "a trainer's seed stream",
    "STREAM_POOL": "a trainer's seed stream",
    "STREAM_VALIDATION": "a trainer's seed stream",
}
"""Names several modules define, one role each: an entry point, a node's name, a model
format's or a trainer's own parts (each module is one of a kind)."""


def _defined(tree: ast.Module) -> list[str]:
    names: list[str] = []
    for node in tree.body:
        if isinstance(node, (ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
            names.append(node.name)
        elif isinstance(node, ast.Assign):
            for target in node.targets:
                elements = target.elts if isinstance(target, ast.Tuple) else [target]
                names += [e.id for e in elements if isinstance(e, ast.Name)]
        elif isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            names.append(node.target.id)
    return [n for n in names if not n.startswith("_")]


def shared_names() -> dict[str, list[str]]:
    """Public module-level name -> the package modules that define it, where more than one."""
    where: dict[str, list[str]] = defaultdict(list)
    for path in sorted(SRC.glob("*/*/**/*.py")):
        if path.name == "setup.py" or ".egg-info" in str(path):
            continue
        for name in _defined(ast.parse(path.read_text(), str(path))):
            where[name].append(str(path.relative_to(SRC)))
    return {name: paths for name, paths in where.items() if len(paths) > 1}


def test_no_name_is_defined_in_two_modules_with_two_meanings():
    collisions = {n: p for n, p in shared_names().items() if n not in PER_MODULE_ROLES}
    assert collisions == {}, "\n".join(f"{n}: {', '.join(p)}" for n, p in collisions.items())


def test_the_check_sees_the_packages_and_every_allowed_name_is_still_shared():
    shared = shared_names()
    assert len(shared["main"]) >= 10  # the commands: the scan reaches every package
    assert set(PER_MODULE_ROLES) <= set(shared), set(PER_MODULE_ROLES) - set(shared)
