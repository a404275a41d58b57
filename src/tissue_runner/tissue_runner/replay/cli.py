"""``tissue-replay``: replay a recorded bag onto the graph, re-estimate it offline, or reindex it.

Live: republish the recorded CDR bytes in recorded order with their original timing (scaled by
``--rate``), for the chosen topics, optionally remapped, so a recorded observation stream drives
a new estimator; reliable topics are published reliable, keeping every message until it is
acknowledged, so none is lost; ``--markers`` also publishes the runner's markers, regenerated
from the replayed meshes and pulls. ``--reindex``: rebuild a bag whose runner was killed
(``reindex.reindex``). Offline (``--offline-estimate OUT``): run an estimator on every
observation of the bag, without DDS, and write a new bag with the observations, true meshes (if
recorded) and the new estimates, at the recorded timestamps.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from tissue_estimator.registry import METHODS
from tissue_model.scenarios import DEFAULT_SCENARIO, SCENARIOS
from tissue_record.bag.reindex import reindex
from tissue_record.layout import METADATA

from .live import replay_live
from .offline import estimate_offline


def _parse_remaps(remaps: list[str]) -> dict[str, str]:
    out = {}
    for item in remaps:
        if ":=" not in item:
            raise SystemExit(f"--remap expects FROM:=TO, got {item!r}")
        src, dst = item.split(":=", 1)
        out[src] = dst
    return out


def split_ros_args(argv: list[str]) -> tuple[list[str], list[str]]:
    """(our arguments, the ROS ones): each ``--ros-args`` section runs to a ``--`` or the end.

    Unlike ``rclpy.utilities.remove_ros_args`` this keeps our own ``--remap FROM:=TO`` values,
    which rcl would take for (deprecated) bare remapping rules."""
    ours: list[str] = []
    ros: list[str] = []
    k = 0
    while k < len(argv):
        if argv[k] != "--ros-args":
            ours.append(argv[k])
            k += 1
            continue
        end = argv.index("--", k + 1) if "--" in argv[k + 1:] else len(argv)
        ros += argv[k:end]
        k = end + 1
    return ours, ros


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, allow_abbrev=False,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("bag", type=Path, help="rosbag2 folder (MCAP)")
    parser.add_argument("--rate", type=float, default=1.0, help="playback speed factor")
    parser.add_argument("--topics", nargs="+", help="replay only these topics (default: all)")
    parser.add_argument("--remap", nargs="+", default=[], metavar="FROM:=TO")
    parser.add_argument("--wait", type=float, default=5.0,
                        help="seconds to wait for a subscriber on every topic before replaying")
    parser.add_argument("--offline-estimate", type=Path, metavar="OUT",
                        help="re-estimate every observation into the new bag OUT, without DDS")
    parser.add_argument("--method", default=METHODS[0], choices=METHODS,
                        help="estimator for --offline-estimate")
    parser.add_argument("--scenario", default=DEFAULT_SCENARIO, choices=list(SCENARIOS),
                        help="scenario for --offline-estimate")
    parser.add_argument("--model-path", help="model file for --offline-estimate")
    parser.add_argument("--no-resets", action="store_true",
                        help="with --topics naming observations, do not also replay the bag's "
                        "tissue/reset_belief (by default they go too, so an estimator that has "
                        "already run takes the replayed frames)")
    parser.add_argument("--markers", action="store_true",
                        help="also publish the runner's markers, regenerated from the replay")
    parser.add_argument("--reindex", action="store_true",
                        help="rebuild the summary and metadata.yaml of a bag whose runner was "
                             "killed, from its complete records; nothing is replayed")
    ours, ros = split_ros_args(sys.argv[1:] if argv is None else argv)
    args = parser.parse_args(ours)
    if args.rate <= 0:
        parser.error("--rate must be > 0")
    if args.reindex:
        try:
            result = reindex(args.bag)
        except (OSError, ValueError) as err:
            parser.error(str(err))
        print(f"reindexed {args.bag}: {result.counts} (stopped at {result.stopped}, "
              f"{result.dropped_bytes} bytes of cut-off tail dropped)")
        sys.exit(0)
    if not (args.bag / METADATA).is_file():
        hint = " (a killed runner's? tissue-replay --reindex rebuilds it)" if any(
            args.bag.glob("*.mcap")) else ""
        parser.error(f"{args.bag} is not a bag folder (no {METADATA}){hint}")
    if args.offline_estimate:
        counts = estimate_offline(args.bag, args.offline_estimate, args.method, args.scenario,
                                  args.model_path)
        print(f"wrote {args.offline_estimate}: {counts}")
        sys.exit(0)
    sys.exit(replay_live(args.bag, args.topics, _parse_remaps(args.remap), args.rate,
                         [parser.prog, *ros], args.wait, args.markers, not args.no_resets))


if __name__ == "__main__":
    main()
