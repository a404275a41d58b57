"""The runner's episode loop: failure policy, metrics.json after every episode, progress bar.
No ROS: the node passes in the function that runs one episode."""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from tqdm import tqdm

from tissue_record.metrics import EpisodeRecord, RunInfo, encode_record, write_metrics


ON_FAILURE = ("continue", "stop")
"""What the runner does after a failed episode."""


@dataclass(frozen=True)
class FailurePolicy:
    """When failed episodes stop the run."""

    on_failure: str = "continue"
    max_consecutive_failures: int = 3
    """Stop after this many failed episodes in a row; 0 = never."""

    def __post_init__(self) -> None:
        if self.on_failure not in ON_FAILURE:
            raise ValueError(f"on_failure must be {' or '.join(ON_FAILURE)}, "
                             f"got {self.on_failure!r}")
        if self.max_consecutive_failures < 0:
            raise ValueError("max_consecutive_failures must be >= 0 (0 = never stop), "
                             f"got {self.max_consecutive_failures}")

    def stops(self, failures_in_row: int) -> bool:
        """Whether the run stops after ``failures_in_row`` failed episodes in a row (>= 1)."""
        return self.on_failure == "stop" or (
            self.max_consecutive_failures > 0
            and failures_in_row >= self.max_consecutive_failures)


def run_episodes(info: RunInfo, run_episode: Callable[[int], EpisodeRecord],
                 metrics_path: Path, policy: FailurePolicy,
                 log_error: Callable[[str], object], progress: bool = True) -> list[EpisodeRecord]:
    """Run ``info.episodes`` episodes, rewriting metrics.json after each (and at the end, also
    when ``run_episode`` raises); returns the records of the episodes that ran."""
    records: list[EpisodeRecord] = []
    encoded: list[str] = []
    failures_in_row = 0
    bar = tqdm(total=info.episodes, desc=f"{info.method} {info.steps}-step", unit="ep",
               disable=not progress, dynamic_ncols=True)
    try:
        for k in range(info.episodes):
            record = run_episode(k)
            records.append(record)
            encoded.append(encode_record(record))
            write_metrics(metrics_path, info, records, encoded)
            bar.update(1)
            if record.failed is None:
                failures_in_row = 0
                continue
            failures_in_row += 1
            log_error(f"episode {record.index} failed: {record.failed}")
            if policy.stops(failures_in_row):
                log_error(f"stopping after {failures_in_row} failed episode(s) in a row")
                break
    finally:
        bar.close()
        write_metrics(metrics_path, info, records, encoded if len(encoded) == len(records) else None)
    return records


def exit_status(info: RunInfo, records: list[EpisodeRecord]) -> int:
    """0 when every episode ran and completed, else 1."""
    complete = len(records) == info.episodes and all(r.failed is None for r in records)
    return 0 if complete else 1
