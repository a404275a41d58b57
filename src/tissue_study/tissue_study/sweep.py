"""The sensing sweep's definition (issue 32, the paper's future work): every estimator at one
step, in each scenario, over observation density, noise and the sensor (the paper's uniform
draw, or the camera-like one), with the oracle as reference. Plain data, like ``study``.

A *setting* is one sensor: how many vertices it observes, with what noise, and which sensor
model. By default the sweep runs two axes through the paper's setting (40 points, sigma 0.02)
for each sensor: density 10, 20, 40, 80 at sigma 0.02 and noise 0.01, 0.02, 0.05 at 40 points
(``axis_settings``); ``grid`` runs their cross product instead (``grid_settings``).

The oracle runs once per scenario, in the paper's setting: it plans on the true mesh, which no
sensor setting changes (the simulator draws observations from a stream of their own, and the
camera's visibility and the instrument's band change what is seen, not the sheet), so its
episodes are the same in every setting. The sweep checks that claim on one more oracle run, at
its harshest setting (``check_setting``), and the report says whether the two agree.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from itertools import product

from tissue_model.observation import NOISE_STD, NUM_OBSERVED

from .study import CAMERA_ON, METHOD_ORDER, REFERENCE_METHOD, Condition

DENSITIES = (10, 20, 40, 80)
"""Vertices observed per step (the paper's 40 among them)."""
NOISES = (0.01, 0.02, 0.05)
"""Observation noise std (the paper's 0.02 among them)."""
UNIFORM, CAMERA = "uniform", "camera"
SENSORS = (UNIFORM, CAMERA)
"""The paper's sensor (vertices drawn from all 900) and the camera-like one
(``tissue_model.observation.observe_camera``, the simulator's default view)."""
SWEEP_STEPS = 1
"""Steps per episode: the sweep asks how estimation under each sensor decides one pull."""
SWEEP_EPISODES = 75
"""Episodes per condition by default (``tissue-sweep --episodes``): chosen so the default
sweep fits its time budget (BENCHMARKS.md has the figures)."""
NEAR_ORACLE = 0.95
"""Recovery at or above this is "within 5% of the oracle"."""
BROKEN = 0.80
"""Recovery below this is where an estimator "breaks"."""


@dataclass(frozen=True, order=True)
class Setting:
    """One sensor: ``observed`` points per step, ``noise`` std, ``sensor`` model."""

    sensor: str
    observed: int
    noise: float

    def __post_init__(self) -> None:
        if self.sensor not in SENSORS:
            raise ValueError(f"sensor must be one of {', '.join(SENSORS)}, got {self.sensor!r}")
        if not 1 <= self.observed <= 900:
            raise ValueError(f"observed points must be in 1..900, got {self.observed}")
        if not self.noise > 0:
            raise ValueError(f"noise must be > 0, got {self.noise}")

    @property
    def paper(self) -> bool:
        return self == PAPER_SETTING

    @property
    def label(self) -> str:
        return f"{self.sensor}, {self.observed} points, sigma {self.noise:g}"

    def condition(self, method: str) -> Condition:
        """``method`` at one step under this sensor; the paper's setting is the study's main
        condition (``learned_1step``), the others name what differs from it
        (``learned_1step_observed-10_noise-0.05_camera-on``)."""
        return Condition(method, SWEEP_STEPS,
                         observed=None if self.observed == NUM_OBSERVED else self.observed,
                         noise=None if self.noise == NOISE_STD else self.noise,
                         camera=CAMERA_ON if self.sensor == CAMERA else None)


PAPER_SETTING = Setting(UNIFORM, NUM_OBSERVED, NOISE_STD)


def setting_of(condition: Condition) -> Setting:
    """The sensor a condition ran with (the paper's where it sets none)."""
    return Setting(CAMERA if condition.camera == CAMERA_ON else UNIFORM,
                   NUM_OBSERVED if condition.observed is None else condition.observed,
                   NOISE_STD if condition.noise is None else condition.noise)


def axis_settings(densities: Sequence[int] = DENSITIES, noises: Sequence[float] = NOISES,
                  sensors: Sequence[str] = SENSORS) -> list[Setting]:
    """Per sensor, the density axis at the paper's noise and the noise axis at the paper's
    density (their common point once)."""
    out: list[Setting] = []
    for sensor in sensors:
        out += [Setting(sensor, m, NOISE_STD) for m in densities]
        out += [Setting(sensor, NUM_OBSERVED, s) for s in noises]
    return list(dict.fromkeys(out))


def grid_settings(densities: Sequence[int] = DENSITIES, noises: Sequence[float] = NOISES,
                  sensors: Sequence[str] = SENSORS) -> list[Setting]:
    """Every sensor x density x noise."""
    return [Setting(c, m, s) for c, m, s in product(sensors, densities, noises)]


def check_setting(settings: Sequence[Setting]) -> Setting | None:
    """The setting where the oracle runs a second time, to check it is the same in every
    setting: the harshest one (the camera where it runs, fewest points, most noise); None if
    every setting is the paper's."""
    others = [s for s in settings if not s.paper]
    if not others:
        return None
    return min(others, key=lambda s: (s.sensor != CAMERA, s.observed, -s.noise))


def sweep_conditions(settings: Sequence[Setting],
                     methods: Sequence[str] | None = None) -> list[Condition]:
    """The sweep's conditions, in the order they run: setting by setting, every estimator but
    the oracle (``methods``: these only; default every registered one); the oracle once in the
    paper's setting, with that setting's group, and once at ``check_setting``."""
    chosen = [m for m in (METHOD_ORDER if methods is None else methods) if m != REFERENCE_METHOD]
    ordered = [PAPER_SETTING, *[s for s in dict.fromkeys(settings) if not s.paper]]
    check = check_setting(settings)
    out: list[Condition] = []
    for setting in ordered:
        if setting.paper:
            out.append(setting.condition(REFERENCE_METHOD))
        if setting.paper and setting not in settings:
            continue  # the reference's setting, though the sweep leaves it out
        out += [setting.condition(m) for m in chosen]
        if setting == check:
            out.append(setting.condition(REFERENCE_METHOD))
    return out
