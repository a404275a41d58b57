"""The runner's warm-up: unrecorded episodes until one completes, each followed by a rewind of
the simulator to the recorded run's first episode, so the recorded run is the same as without
a warm-up. No ROS: the node passes how to run a try, rewind and learn a late reset's episode.

A first observation published while DDS discovery is still settling between the other nodes
can be lost to a reader although every node already sees every other; the warm-up is what
makes that loss cost a try instead of a recorded episode.
"""
from __future__ import annotations

import time
from collections.abc import Callable

from tissue_record.metrics import EpisodeRecord


def warm_up(run_try: Callable[[], EpisodeRecord], rewind: Callable[[int], str | None],
            late_reset_episode: Callable[[], int | None], first_episode: int | None,
            timeout: float, warn: Callable[[str], object], debug: Callable[[str], object],
            clock: Callable[[], float] = time.monotonic) -> int:
    """Run tries (``run_try``: one unrecorded episode) until one completes or ``timeout`` s
    pass; the number of tries.

    After each try the simulator is rewound (``rewind``: the refusal, or None) to the recorded
    run's first episode: ``first_episode``, or else the first episode the simulator answered,
    a try's own or, when its reset was answered after the try gave up, the one
    ``late_reset_episode`` reports. Never the last try's: a reset answered late has moved
    the simulator on unseen."""
    deadline = clock() + timeout
    first = first_episode
    tries = 0
    while True:
        tries += 1
        record = run_try()
        if first is None:
            first = record.index if record.index >= 0 else late_reset_episode()
        if first is not None:  # run that episode again
            refused = rewind(first)
            if refused:
                warn(f"could not rewind the simulator after the warm-up episode ({refused}); "
                     "the recorded run starts one episode later")
        if record.failed is None:
            return tries
        if clock() >= deadline:
            warn(f"warm-up did not complete in {tries} tries, last: {record.failed}; "
                 "starting anyway")
            return tries
        # Said once, in the start-up line (the tries): a first message lost to discovery is
        # what the warm-up is for.
        debug(f"warm-up try {tries}: {record.failed}")
