"""The run-folder layout: every file and folder name a run or a study writes, and every key of
``metrics.json`` and ``experiment.json`` that more than one module reads. One place, so a
writer and its readers cannot disagree. No rclpy, no numpy.

A study's folder (``tissue-experiment``)::

    <run>/experiment.json        EXPERIMENT_FILE: settings, plan, elapsed times, exit codes
    <run>/runner.log             RUNNER_LOG: the runners' output, errors too
    <run>/sessions/<session>/    SESSIONS: the kept nodes' logs, one folder per session
    <run>/report.md, summary.json, *.png    REPORT_FILE, SUMMARY_FILE: the report
    <run>/<scenario>/<condition>/           one run folder per condition

A run's folder (``tissue-runner``, ``tissue-graph``)::

    metrics.json                 METRICS_FILE: the episodes' exposures (``metrics``)
    params.yaml                  PARAMS_FILE: the merged parameters of every node
    bag/                         BAG_FOLDER: rosbag2 folder, MCAP, with METADATA
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any

# Files and folders.
EXPERIMENT_FILE = "experiment.json"
"""A study's record (``tissue-experiment``: settings, runs, exit codes; ``resume``), in the
folder above its scenarios."""
RUNNER_LOG = "runner.log"
"""A study's runners' output (their errors too), in the folder above its scenarios."""
SESSIONS = "sessions"
"""The session nodes' logs (``tissue_study.graphs.session``), one folder per session."""
REPORT_FILE = "report.md"
"""The study's report (``tissue-report``), in the study's folder."""
SUMMARY_FILE = "summary.json"
"""The report's numbers, machine-readable, beside ``REPORT_FILE``."""
METRICS_FILE = "metrics.json"
"""A run folder's metrics (``metrics.write_metrics``)."""
PARAMS_FILE = "params.yaml"
"""The merged parameters of one run, written into its folder beside bag/ and metrics.json."""
BAG_FOLDER = "bag"
"""A run folder's bag (rosbag2 folder, MCAP), as the runner records it."""
METADATA = "metadata.yaml"
"""A rosbag2 folder's metadata, written when its writer closes (``bag.reindex`` rebuilds it)."""

# metrics.json's ``extra`` keys.
BAG_KEY = "bag"
"""metrics.json's ``extra`` key of the folder's bag, relative to the run folder (the runner
writes ``BAG_FOLDER``; a condition read off another's run, ``twin_prefix``, that one's)."""
FRAMES_KEY = "frames_per_step"
"""metrics.json's ``extra`` key of the frames the simulator published per observation (the plan
asked on the last); a run without it had one."""
PREFIX_KEY = "first_steps_of"
"""metrics.json's ``extra`` key naming the condition (a sibling folder) whose run it is read
off; experiment.json's key of ``{run: source run}`` (``shard.run_key``) for every such run."""

# experiment.json's keys.
SETTINGS_KEY = "settings"
"""experiment.json's copy of what a resumed study must run with (``StudySettings``)."""
LAUNCHER_KEY = "pid"
"""experiment.json's process id of the tissue-experiment that ran it: a resumed study waits
for that one's nodes to end (``lifetime.wait_for_orphans``)."""
STOPPED_KEY = "stopped_by"
"""experiment.json's line on the failed write that stopped the study, if one did."""
RESUMED_KEY = "resumed"
"""experiment.json's list of resumptions: ``{"started", "runs", "jobs"}`` each."""
SHARD_KEY = "shard"
"""experiment.json's record of the shard a run folder holds: ``{"index", "count", "runs"}``
(``runs``: its run keys, in plan order); the full plan is the record's ``conditions``."""
MERGED_KEY = "merged_from"
"""A merged experiment.json's list of the shards it was merged from (``merge``)."""
ELAPSED_KEY = "elapsed_s"
"""experiment.json's ``{run: seconds}`` of every run, in plan order."""
EXIT_CODES_KEY = "exit_codes"
"""experiment.json's ``{run: exit status}`` of every run, in plan order."""


def read_json(path: Path) -> dict[str, Any]:
    """A JSON object file, {} if missing or not an object."""
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return {}
    return data if isinstance(data, dict) else {}
