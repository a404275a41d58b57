"""Episode metrics: per-episode exposures, run summaries and the metrics.json file. No ROS."""
from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from tissue_contract.runtime.lifetime import writing


SUCCESS_THRESHOLD = 0.05
"""An episode succeeds when its final exposure beats its initial exposure by more than this."""
IMPROVABLE_BELOW = 0.95
"""Success is possible only from an initial exposure below 1 - SUCCESS_THRESHOLD."""
FULLY_EXPOSED = 1.0


@dataclass
class EpisodeRecord:
    """One episode: exposures before the first pull and after each pull, and the header stamps
    (integer nanoseconds) of the true meshes they were computed from."""

    index: int
    exposures: list[float] = field(default_factory=list)
    stamps: list[int] = field(default_factory=list)
    failed: str | None = None
    """Why the episode did not complete (a node went silent), else None."""
    reset_ns: int | None = None
    """When the runner asked for the episode's reset (ns, its clock: a bag's log time)."""

    @property
    def improvement(self) -> float | None:
        if self.failed is not None or len(self.exposures) < 2:
            return None
        return self.exposures[-1] - self.exposures[0]


@dataclass(frozen=True)
class RunInfo:
    """What a run ran with."""

    scenario: str
    method: str
    num_candidates: int
    steps: int
    seed: int
    episodes: int
    extra: dict[str, Any] = field(default_factory=dict)


def summarise(records: list[EpisodeRecord]) -> dict[str, Any]:
    """Mean improvement and success rate over the completed episodes, with the episode counts."""
    done = [r for r in records if r.improvement is not None]
    improvements = np.array([r.improvement for r in done], dtype=np.float64)
    initial = np.array([r.exposures[0] for r in done], dtype=np.float64)
    return {
        "episodes_completed": len(done),
        "episodes_failed": len(records) - len(done),
        "mean_improvement": float(improvements.mean()) if done else None,
        "success_rate": float((improvements > SUCCESS_THRESHOLD).mean()) if done else None,
        "fully_exposed_share": float((initial >= FULLY_EXPOSED).mean()) if done else None,
        "improvable_episodes": int((initial < IMPROVABLE_BELOW).sum()),
    }


def write_metrics(path: Path, info: RunInfo, records: list[EpisodeRecord],
                  encoded: list[str] | None = None) -> None:
    """Write metrics.json atomically (a crash never leaves half a file).

    One episode record per line. ``encoded``: the records already encoded by
    ``encode_record`` (the runner rewrites the file after every episode; re-encoding every
    record each time made that quadratic)."""
    head = {**asdict(info), **summarise(records)}
    lines = encoded if encoded is not None else [encode_record(r) for r in records]
    if len(lines) != len(records):
        raise ValueError(f"{len(lines)} encoded records for {len(records)} records")
    body = ",\n".join(f"  {line}" for line in lines)
    text = (json.dumps(head, indent=1)[:-2]
            + (',\n "episode_records": [\n' + body + "\n ]\n}" if lines
               else ',\n "episode_records": []\n}'))
    path = Path(path)
    tmp = path.with_suffix(".json.tmp")
    with writing(tmp):
        tmp.write_text(text)
    os.replace(tmp, path)


def encode_record(record: EpisodeRecord) -> str:
    """One episode record as metrics.json holds it (one JSON line)."""
    return json.dumps(asdict(record))


def load_metrics(path: Path) -> tuple[RunInfo, list[EpisodeRecord]]:
    return metrics_from_json(json.loads(Path(path).read_text()))


def metrics_from_json(data: dict[str, Any]) -> tuple[RunInfo, list[EpisodeRecord]]:
    """The run info and episode records of metrics.json's parsed content (KeyError, TypeError
    for content that is not metrics.json's)."""
    info = RunInfo(**{k: data[k] for k in RunInfo.__dataclass_fields__})
    return info, [EpisodeRecord(**r) for r in data["episode_records"]]
