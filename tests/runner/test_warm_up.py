"""The runner's warm-up as a plain function (tissue_runner.warm_up): tries until one completes,
then the simulator rewound to the recorded run's first episode, never to the last try's."""
from __future__ import annotations

from tissue_record.metrics import EpisodeRecord
from tissue_runner.warm_up import warm_up


class Graph:
    """A simulator seen through the warm-up's three calls: each try's reset moves it on."""

    def __init__(self, outcomes: list[tuple[int, str | None]], late: int | None = None,
                 refuse: str | None = None) -> None:
        self.outcomes, self.late, self.refuse = list(outcomes), late, refuse
        self.rewinds: list[int] = []
        self.said: list[str] = []

    def run_try(self) -> EpisodeRecord:
        index, failed = self.outcomes.pop(0)
        return EpisodeRecord(index=index, failed=failed)

    def rewind(self, episode: int) -> str | None:
        self.rewinds.append(episode)
        return self.refuse

    def late_reset_episode(self) -> int | None:
        return self.late


def _warm(graph: Graph, first_episode: int | None = None, timeout: float = 60.0,
          clock=None) -> int:
    kwargs = {} if clock is None else {"clock": clock}
    return warm_up(graph.run_try, graph.rewind, graph.late_reset_episode, first_episode, timeout,
                   graph.said.append, lambda line: None, **kwargs)


def test_a_first_try_that_completes_is_the_only_one_and_its_episode_runs_again():
    graph = Graph([(0, None)])
    assert _warm(graph) == 1
    assert graph.rewinds == [0] and graph.said == []


def test_later_tries_rewind_to_the_first_answered_episode_not_the_last_tries():
    graph = Graph([(0, "no estimate"), (1, "no pull"), (2, None)])
    assert _warm(graph) == 3
    assert graph.rewinds == [0, 0, 0]


def test_a_reset_answered_after_its_try_gave_up_names_the_first_episode():
    # The first try never saw its reset's reply (index -1); the simulator answered it late.
    graph = Graph([(-1, "no reset reply"), (4, None)], late=3)
    assert _warm(graph) == 2
    assert graph.rewinds == [3, 3]


def test_first_episode_wins_over_what_the_simulator_answered():
    graph = Graph([(5, "no pull"), (6, None)])
    assert _warm(graph, first_episode=2) == 2
    assert graph.rewinds == [2, 2]


def test_past_the_timeout_it_starts_anyway_and_says_why():
    times = iter([0.0, 5.0, 11.0])
    graph = Graph([(0, "no estimate"), (1, "no pull")])
    assert _warm(graph, timeout=10.0, clock=lambda: next(times)) == 2
    assert graph.said == ["warm-up did not complete in 2 tries, last: no pull; starting anyway"]


def test_a_refused_rewind_is_said():
    graph = Graph([(0, None)], refuse="parameter is read-only")
    assert _warm(graph) == 1
    assert graph.said == ["could not rewind the simulator after the warm-up episode "
                          "(parameter is read-only); the recorded run starts one episode later"]
