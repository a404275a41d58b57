"""Reading and writing the estimators' model files: safetensors (loads without executing code),
numpy tensors plus string metadata with a ``format`` tag. Each model module (``learned_mlp``,
``gaussian_prior``, ``residual_mlp``) says what goes in and checks what comes out."""
from __future__ import annotations

from pathlib import Path

import numpy as np


def write_model_file(path: str | Path, tensors: dict[str, np.ndarray],
                     metadata: dict[str, str]) -> None:
    from safetensors.numpy import save

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    # Through bytes, not save_file: that creates the file 0600, unreadable to other users.
    path.write_bytes(save(tensors, metadata=metadata))


def read_model_file(path: Path, expected_format: str) -> tuple[dict[str, np.ndarray],
                                                               dict[str, str]]:
    """Tensors and metadata of a model file. FileNotFoundError if there is none; ValueError (or
    safetensors' own error, which the callers report as corrupt) if it is not of
    ``expected_format``."""
    from safetensors import safe_open

    if not path.is_file():
        raise FileNotFoundError(f"model file {path} does not exist")
    with safe_open(str(path), framework="numpy") as f:
        metadata = f.metadata() or {}
        tensors = {k: f.get_tensor(k) for k in f.keys()}  # noqa: SIM118 (not a dict)
    if metadata.get("format") != expected_format:
        raise ValueError(f"format is {metadata.get('format')!r}, expected {expected_format!r}")
    return tensors, metadata
