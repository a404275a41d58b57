"""The simulator's world from its parameters: every parameter ``SheetWorld`` and its frames are
built from, declared once (name, default, description) for the node, ``tissue-sim``, and read
from a params file's block by the in-process loop (which, like the runner in the graph, sets
the episode's shape from the runner's block), so the graph and the loop are configured by one
path. No rclpy: each function takes ``p``, which declares one parameter, ``(name, default,
description, read_only=True)``, and returns its value (``tissue_contract.runtime.ros_node.declare``
bound to a node, or ``block_reader``).
"""
from __future__ import annotations

import inspect
from collections.abc import Callable, Mapping
from typing import Any

from tissue_model.observation import ARM_BASE, FIELD_OF_VIEW, INSTRUMENT_WIDTH, CameraView
from tissue_model.scenarios import DEFAULT_SCENARIO, SCENARIOS, get_scenario

from .faults import NO_FAULTS, SensorFaults
from .world import SheetWorld

_WORLD = {name: param.default
          for name, param in inspect.signature(SheetWorld.__init__).parameters.items()
          if param.default is not inspect.Parameter.empty}
"""``SheetWorld``'s defaults: the node's, written once (there)."""

PULLS_PER_EPISODE = "pulls_per_episode"
FRAMES_PER_STEP = "frames_per_step"


def declare_world(p: Callable[..., Any]) -> SheetWorld:
    """The world the parameters declared through ``p`` describe (``ValueError`` naming a bad
    value). Settable at run time, from the next reset: ``pulls_per_episode`` and the faults."""
    scenario = get_scenario(p("scenario", DEFAULT_SCENARIO,
                              "target placement: " + " | ".join(SCENARIOS)))
    pulls = p(PULLS_PER_EPISODE, _WORLD["pulls_per_episode"],
              "pulls accepted per episode, 0 = unlimited; later ones are ignored. The runner "
              "sets it to its `steps`; a new value takes effect at the next reset",
              read_only=False)
    check_pulls_per_episode(pulls)
    return SheetWorld(
        scenario,
        seed=p("seed", 0, "episode k is the same state for the same seed"),
        num_observed=p("num_observed", _WORLD["num_observed"], "vertices observed per step"),
        noise_std=p("noise_std", _WORLD["noise_std"], "std of the Gaussian noise on observed coordinates"),
        pulls_per_episode=pulls,
        first_episode=p("first_episode", _WORLD["first_episode"],
                        "index of the episode the first reset starts"),
        grasp_tolerance=p("grasp_tolerance", _WORLD["grasp_tolerance"],
                          "max distance from a grasp point to the nearest true vertex"),
        max_displacement=p("max_displacement", _WORLD["max_displacement"],
                           "longest pull accepted"),
        faults=SensorFaults(
            outlier_share=p("outlier_share", NO_FAULTS.outlier_share,
                            "share of points moved to uniform random positions in the "
                            "workspace (index kept; from the next reset)",
                            read_only=False),
            swap_share=p("swap_share", NO_FAULTS.swap_share, "share of points carrying a random unobserved "
                         "vertex's index (position kept; from the next reset)",
                         read_only=False),
            blind_probability=p("blind_probability", NO_FAULTS.blind_probability,
                                "probability that a step's observation has no points "
                                "(from the next reset)", read_only=False)),
        camera=declare_camera(p))


def declare_frames_per_step(p: Callable[..., Any]) -> int:
    """Frames after each reset and pull (K), checked."""
    frames = p(FRAMES_PER_STEP, 1, "frames published after each reset and pull, a plan "
               "requested on the last; the runner sets it to its `frames_per_step`; a new "
               "value takes effect at the next reset", read_only=False)
    check_frames_per_step(frames)
    return int(frames)


def declare_camera(p: Callable[..., Any]) -> CameraView | None:
    """The camera-like sensor's parameters (tissue_model.observation.CameraView), None when
    ``camera`` is false (the nominal sensor, the paper's)."""
    on = p("camera", False, "camera-like sensor: only vertices in the field of view, not under "
           "the instrument and not where the sheet covers itself, then up to num_observed of "
           "them (false: num_observed drawn from all vertices, the paper's sensor)")
    view = CameraView(
        field_of_view=tuple(p("camera_view", list(FIELD_OF_VIEW), "camera sensor: the field of "
                              "view [x_min, x_max, y_min, y_max] in the sheet's frame")),
        instrument_width=p("instrument_width", INSTRUMENT_WIDTH, "camera sensor: width of the "
                           "instrument's band, from the last pull's release point to arm_base"),
        arm_base=tuple(p("arm_base", list(ARM_BASE), "camera sensor: [x, y] where the "
                         "instrument's shaft leaves the view toward the arm")))
    return view if on else None


def block_reader(values: Mapping[str, Any]) -> Callable[..., Any]:
    """A ``p`` that reads a node's block of a params file (its ``ros__parameters``): the
    value set there, else the default."""
    def read(name: str, default: Any, description: str = "", read_only: bool = True) -> Any:
        return values.get(name, default)
    return read


def check_pulls_per_episode(value: object) -> None:
    if not isinstance(value, int) or value < 0:
        raise ValueError(f"{PULLS_PER_EPISODE} must be an integer >= 0 (0 = unlimited), "
                         f"got {value!r}")


def check_frames_per_step(value: object) -> None:
    if not isinstance(value, int) or value < 1:
        raise ValueError(f"{FRAMES_PER_STEP} must be an integer >= 1, got {value!r}")
