"""``tissue-train``: fit one method's model file, seeded, on data made on the fly.

``--model`` is any registered method with a trainer (``registry.trainable_methods``; its
``Registration.trainer``), the flags after it are the fields of that trainer's config, and the
file goes to ``./<scenario><model_suffix>.safetensors`` unless ``--out`` says otherwise: the
name the method's estimator reads (``Registration.model_path``).
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path
from typing import Any

from tqdm import tqdm

from tissue_model.scenarios import SCENARIOS

from ..interface import Trainer
from ..registry import registration, trainable_methods

DEFAULT_MODEL = "learned"
"""What ``tissue-train`` fits without ``--model``: the paper's PCA-12 MLP."""


def add_config_flags(parser: argparse.ArgumentParser, config_type: type) -> None:
    """One ``--flag`` per field of a config dataclass, with its default."""
    defaults = config_type()
    for f in dataclasses.fields(config_type):
        flag = "--" + f.name.replace("_", "-")
        default = getattr(defaults, f.name)
        if f.name == "scenario":
            parser.add_argument(flag, default=default, choices=sorted(SCENARIOS))
        elif isinstance(default, bool):
            parser.add_argument(flag, default=default, action=argparse.BooleanOptionalAction)
        else:
            parser.add_argument(flag, type=type(default), default=default)


def _parse(argv: list[str] | None) -> tuple[Trainer, Any, Path, bool]:
    models = trainable_methods()
    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--model", choices=models, default=DEFAULT_MODEL)
    entry = registration(pre.parse_known_args(argv)[0].model)
    parser = argparse.ArgumentParser(prog="tissue-train", description=__doc__.split("\n")[0],
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("--model", choices=models, default=DEFAULT_MODEL,
                        help="what to fit (the flags below are that model's)")
    trainer = entry.load_trainer()
    add_config_flags(parser, trainer.config_type)
    parser.add_argument("--out", type=Path, default=None,
                        help="model file to write (default: ./<scenario>[_<model>].safetensors)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    args = vars(parser.parse_args(argv))
    args.pop("model")
    out = args.pop("out") or Path(f"{args['scenario']}{entry.model_suffix}.safetensors")
    quiet = args.pop("no_progress")
    return trainer, trainer.config_type(**args), out, not quiet


def main(argv: list[str] | None = None) -> None:
    trainer, config, out, progress = _parse(argv)
    model = trainer.train(config, progress, lambda line: tqdm.write(line, file=sys.stderr))
    model.save(out)
    summary = {k: v for k, v in model.info.items() if k != "history"}
    print(json.dumps({"model": str(out), **summary}))


if __name__ == "__main__":
    main()
