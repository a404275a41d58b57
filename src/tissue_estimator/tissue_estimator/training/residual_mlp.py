"""``tissue-train --model residual_mlp``: train the residual network on top of a gaussian model,
seeded, on data made on the fly (torch; the estimator itself is numpy,
``tissue_estimator.residual_mlp``).

1. The gaussian model (``gaussian_prior``; the shipped one of the scenario by default) gives
   the prior; its tensors are copied into the output file.
2. A state pool of ``pool_initial`` random initial states plus ``pool_rollouts`` rollouts of two
   planner pulls on the gaussian estimate (``rollouts``: their initial, one-pull and two-pull
   states), because step 2 sees post-pull states. Every epoch after the first replaces
   ``refresh_initial`` initial states and ``refresh_rollouts`` rollouts with fresh ones.
3. Every step draws ``batch_size`` pool states and a *fresh* observation of each. A share
   ``range_share`` of the batches uses a point count log-uniform in
   ``[min_observed, max_observed]`` and a noise log-uniform in ``[min_noise, max_noise]`` (the
   robustness grid), the rest the nominal ``num_observed`` / ``noise_std``. The gaussian
   posteriors of the batch are the estimator's own (``belief.condition_batch``: the numbers
   ``belief.condition`` gives the estimator).
4. Loss: the paper's geometry-regularised loss (``losses``: reconstruction + smoothness +
   stretch) of the corrected mesh, plus ``nll_weight`` times the Gaussian negative
   log-likelihood of the (detached) corrected error under ``exp(s_v) C_v`` for the first
   ``nll_samples`` states of the batch, ``C_v`` the gaussian posterior marginal. Adam, cosine
   learning-rate decay.
5. Calibration: ``covariance_scale`` puts 95% of the true vertices of ``calibration_rollouts``
   rollouts (initial and post-pull states) inside their 95% ellipse, through the numpy
   inference.
6. Validation: RMSE of ``val_rollouts`` rollouts' initial and post-pull states at the nominal
   observation, gaussian and corrected.

Every random draw comes from a numpy generator keyed by (stream, seed) and torch is seeded, so
the same config gives the same model (bit-identical on CPU with the same thread count).
"""
from __future__ import annotations

import dataclasses
import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from tissue_contract.grid import COLS, NUM_VERTICES, ROWS
from tissue_model.observation import NOISE_STD, NUM_OBSERVED, observe_batch
from tissue_model.scenarios import DEFAULT_SCENARIO, get_scenario, sample_states
from torch import nn
from tqdm import tqdm

from ..belief import STATE_DIM, Belief, condition, condition_batch
from ..calibration import calibration_scale, inside_ellipse
from ..gaussian_prior import GaussianPrior, load_gaussian
from ..interface import Trainer
from ..residual_mlp import (
    CHANNELS,
    VERTEX_FEATURES,
    ResidualEstimator,
    ResidualModel,
    encode_batch,
    input_scale,
    movable_mask,
    num_inputs,
    whitening,
)
from .losses import geometry_regularised_loss
from .rollouts import rollouts

# Random streams, disjoint from tissue-train's (101..104), the gaussian fit's (201..203).
STREAM_POOL, STREAM_ROLLOUTS, STREAM_OBSERVATIONS, STREAM_VALIDATION, STREAM_CALIBRATION = \
    301, 302, 303, 304, 305
OUTPUT_SCALE = 0.01
LOG_SCALE_LIMIT = 8.0
"""Network output -> mean correction (the gaussian's RMSE is 0.02-0.03)."""


@dataclass(frozen=True)
class ResidualConfig:
    scenario: str = DEFAULT_SCENARIO
    seed: int = 0
    gaussian_model: str = ""
    """Gaussian model file; empty: the shipped ``models/<scenario>_gaussian.safetensors``."""
    hidden: int = 384
    num_observed: int = NUM_OBSERVED
    noise_std: float = NOISE_STD
    range_share: float = 0.5
    min_observed: int = 10
    max_observed: int = 160
    min_noise: float = 0.005
    max_noise: float = 0.05
    smoothness_weight: float = 0.1
    stretch_weight: float = 0.1
    nll_weight: float = 1e-4
    nll_samples: int = 32
    epochs: int = 4
    steps_per_epoch: int = 75
    batch_size: int = 256
    learning_rate: float = 3e-3
    pool_initial: int = 6000
    pool_rollouts: int = 1200
    refresh_initial: int = 400
    refresh_rollouts: int = 60
    val_rollouts: int = 200
    calibration_rollouts: int = 250
    correct_fused: bool = False
    """Apply the correction on fused step-2 posteriors. Measured (1,000 held-out two-pull
    rollouts) to hurt: step-2 RMSE 0.0192 -> 0.0200 (``paper``), 0.01510 -> 0.01514
    (``beyond_edge``), so the estimator returns the fused gaussian posterior there."""
    threads: int = 2
    device: str = "auto"


class ResidualNet(nn.Module):
    """input -> hidden -> hidden -> 1800 corrections + 900 log-scales; last layer zero.
    The input is dense (``dense_inputs``): a gather in training is slower on a CPU."""

    def __init__(self, rank: int, hidden: int) -> None:
        super().__init__()
        self.mlp = nn.Sequential(nn.Linear(num_inputs(rank), hidden), nn.ReLU(),
                                 nn.Linear(hidden, hidden), nn.ReLU(),
                                 nn.Linear(hidden, STATE_DIM + NUM_VERTICES))
        last = self.mlp[4]
        assert isinstance(last, nn.Linear)
        nn.init.zeros_(last.weight)  # start at the gaussian answer
        nn.init.zeros_(last.bias)

    def forward(self, inputs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, F) -> corrections (B, 1800) before ``OUTPUT_SCALE``, log-scales (B, 900)."""
        out = self.mlp(inputs)
        return out[:, :STATE_DIM], out[:, STATE_DIM:]


def dense_inputs(indices: np.ndarray, vertex: np.ndarray, rest: np.ndarray) -> np.ndarray:
    """``encode_batch``'s parts as the dense (B, 900 * 3 + k + 2) network input."""
    b = vertex.shape[0]
    dense = np.zeros((b, NUM_VERTICES, CHANNELS), dtype=np.float32)
    dense[np.arange(b)[:, None], np.asarray(indices, np.intp)] = vertex
    return np.concatenate([dense.reshape(b, VERTEX_FEATURES), rest], axis=1)


def _vertex_covariances(posteriors: list[Belief], device: torch.device) -> torch.Tensor:
    """(b, 900, 3) raw vertex covariances (xx, xy, yy) of posteriors, as the estimator's."""
    covs = np.stack([post.vertex_covariances().reshape(NUM_VERTICES, 3) for post in posteriors])
    return torch.from_numpy(covs).to(device)


def vertex_nll(errors: torch.Tensor, covariances: torch.Tensor, log_scale: torch.Tensor) -> torch.Tensor:
    """Mean 2-d Gaussian NLL (up to constants) of errors (b, 900, 2) under exp(s) C, s clamped
    to +-LOG_SCALE_LIMIT: a vertex that never moves (errors 0) would drive s to -inf (NaN)."""
    log_scale = torch.clamp(log_scale, -LOG_SCALE_LIMIT, LOG_SCALE_LIMIT)
    xx, xy, yy = covariances.unbind(-1)
    ex, ey = errors.unbind(-1)
    det = torch.clamp(xx * yy - xy**2, min=1e-30)
    mahalanobis = torch.clamp((yy * ex**2 - 2 * xy * ex * ey + xx * ey**2) / det, max=1e4)
    return (0.5 * mahalanobis * torch.exp(-log_scale) + log_scale).mean()


def _device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(name)


def _gaussian_path(config: ResidualConfig) -> Path:
    if config.gaussian_model:
        return Path(config.gaussian_model)
    from ..registry import default_model_path

    return default_model_path(config.scenario, "gaussian")


def _rollout_states(config: ResidualConfig, prior: GaussianPrior, rng: np.random.Generator,
                    count: int) -> list[np.ndarray]:
    """Initial, one-pull and two-pull states of ``count`` rollouts on the gaussian estimate."""
    base = prior.belief()

    def estimate(indices: np.ndarray, points: np.ndarray) -> np.ndarray:
        return condition(base, indices, points, config.noise_std).mesh()

    from threadpoolctl import threadpool_limits

    with threadpool_limits(1):
        return rollouts(get_scenario(config.scenario), rng, count, estimate, 2,
                        config.num_observed, config.noise_std).states


def _draw_observation(config: ResidualConfig, rng: np.random.Generator) -> tuple[int, float]:
    if rng.uniform() < config.range_share:
        m = round(math.exp(rng.uniform(math.log(config.min_observed),
                                           math.log(config.max_observed))))
        sigma = float(math.exp(rng.uniform(math.log(config.min_noise), math.log(config.max_noise))))
        return m, sigma
    return config.num_observed, config.noise_std


def train_residual(config: ResidualConfig, progress: bool = True,
                   log: Callable[[str], None] = lambda line: tqdm.write(line, file=sys.stderr)
                   ) -> ResidualModel:
    """Train one model; returns it with the config and the measured figures in ``info``."""
    scenario = get_scenario(config.scenario)
    start = time.perf_counter()
    torch.manual_seed(config.seed)
    torch.set_num_threads(config.threads)
    device = _device(config.device)

    def rng(stream: int) -> np.random.Generator:
        return np.random.default_rng([stream, config.seed])

    gaussian = load_gaussian(_gaussian_path(config))
    prior = gaussian.prior
    scale = input_scale(prior)
    projection = whitening(prior)
    base = prior.belief()
    mask = torch.from_numpy(movable_mask()).to(device)

    pool_rng, roll_rng = rng(STREAM_POOL), rng(STREAM_ROLLOUTS)
    initial = sample_states(scenario, pool_rng, config.pool_initial).states
    rolled = np.concatenate(_rollout_states(config, prior, roll_rng, config.pool_rollouts))
    log(f"pool: {len(initial)} initial states + {config.pool_rollouts} rollouts "
        f"({time.perf_counter() - start:.0f}s)")

    def inputs_of(idx: np.ndarray, pts: np.ndarray, sigma: float, covariances: int = 0):
        posteriors = condition_batch(base, idx, pts, sigma)
        means = np.stack([post.posterior_mean() for post in posteriors])
        vertex, rest = encode_batch(prior.mean, scale, projection, idx, pts, means, sigma)
        inputs = torch.from_numpy(dense_inputs(idx, vertex, rest)).to(device)
        covs = _vertex_covariances(posteriors[:covariances], device) if covariances else None
        return inputs, torch.from_numpy(means).to(device).float(), covs

    net = ResidualNet(prior.rank, config.hidden).to(device)
    optimiser = torch.optim.Adam(net.parameters(), lr=config.learning_rate)
    total_steps = config.epochs * config.steps_per_epoch
    schedule = torch.optim.lr_scheduler.LambdaLR(
        optimiser, lambda step: 0.5 * (1.0 + math.cos(math.pi * min(step, total_steps) / total_steps)))
    obs_rng = rng(STREAM_OBSERVATIONS)
    history = []
    ring_initial = ring_rolled = 0
    for epoch in range(1, config.epochs + 1):
        if epoch > 1:
            fresh = sample_states(scenario, pool_rng, config.refresh_initial).states
            slots = (ring_initial + np.arange(len(fresh))) % len(initial)
            initial[slots], ring_initial = fresh, int(slots[-1] + 1) % len(initial)
            if config.refresh_rollouts:
                fresh = np.concatenate(_rollout_states(config, prior, roll_rng,
                                                       config.refresh_rollouts))
                slots = (ring_rolled + np.arange(len(fresh))) % len(rolled)
                rolled[slots], ring_rolled = fresh, int(slots[-1] + 1) % len(rolled)
        pool = np.concatenate([initial, rolled])
        net.train()
        sums = np.zeros(3)
        steps = tqdm(range(config.steps_per_epoch), desc=f"epoch {epoch}/{config.epochs}",
                     leave=False, disable=not progress, file=sys.stderr)
        for _ in steps:
            truth_np = pool[obs_rng.integers(0, len(pool), size=config.batch_size)]
            m, sigma = _draw_observation(config, obs_rng)
            idx, pts = observe_batch(truth_np, obs_rng, m, sigma)
            n_cov = config.nll_samples if config.nll_weight > 0 else 0
            inputs, means, covs = inputs_of(idx, pts, sigma, n_cov)
            truth = torch.from_numpy(truth_np).to(device)
            delta, log_scale = net(inputs)
            pred = (means + delta * OUTPUT_SCALE * mask).reshape(-1, ROWS, COLS, 2)
            terms = geometry_regularised_loss(pred, truth, config.smoothness_weight,
                                              config.stretch_weight)
            loss = terms.total
            nll = torch.zeros(())
            if covs is not None:
                err = (pred[:len(covs)].detach() - truth[:len(covs)]).reshape(len(covs), -1, 2)
                nll = vertex_nll(err, covs, log_scale[:len(covs)])
                loss = loss + config.nll_weight * nll
            optimiser.zero_grad(set_to_none=True)
            loss.backward()
            optimiser.step()
            schedule.step()
            sums += [loss.item(), terms.reconstruction.item(), nll.item()]
        mean_terms = sums / config.steps_per_epoch
        history.append({"epoch": epoch, "loss": mean_terms[0], "reconstruction": mean_terms[1],
                        "nll": mean_terms[2], "seconds": time.perf_counter() - start})
        log(f"epoch {epoch:3d}  loss {mean_terms[0]:.3e}  recon {mean_terms[1]:.3e}  "
            f"nll {mean_terms[2]:.3f}  ({time.perf_counter() - start:.0f}s)")

    weights = {k: v.detach().cpu().numpy() for k, v in net.state_dict().items()}
    model = ResidualModel(gaussian, weights, {**dataclasses.asdict(config), "input_scale": scale,
                                              "output_scale": OUTPUT_SCALE,
                                              "covariance_scale": 1.0})
    cal = _evaluate(model, config, rng(STREAM_CALIBRATION), config.calibration_rollouts)
    cov_scale = calibration_scale(cal["errors"], cal["covariances"])
    model = dataclasses.replace(model, config={**model.config, "covariance_scale": cov_scale})
    log(f"calibration: raw coverage {100 * cal['coverage']:.1f}%, scale {cov_scale:.3f}")
    val = _evaluate(model, config, rng(STREAM_VALIDATION), config.val_rollouts)
    info = {"val_rmse_initial": val["rmse_initial"], "val_rmse_post_pull": val["rmse_post"],
            "val_rmse_gaussian_initial": val["gauss_initial"],
            "val_rmse_gaussian_post_pull": val["gauss_post"], "val_coverage": val["coverage"],
            "raw_coverage": cal["coverage"], "train_seconds": round(time.perf_counter() - start, 1),
            "device": str(device), "threads": config.threads, "torch": torch.__version__,
            "history": history}
    log(f"done: validation RMSE initial {info['val_rmse_initial']:.5f} (gaussian "
        f"{info['val_rmse_gaussian_initial']:.5f}), post-pull {info['val_rmse_post_pull']:.5f} "
        f"(gaussian {info['val_rmse_gaussian_post_pull']:.5f}), coverage "
        f"{100 * val['coverage']:.1f}%, {info['train_seconds']:.0f}s")
    return dataclasses.replace(model, info=info)


def _evaluate(model: ResidualModel, config: ResidualConfig, rng: np.random.Generator,
              count: int) -> dict:
    """Numpy-inference errors, covariances and RMSEs on ``count`` rollouts (nominal sensor)."""
    from threadpoolctl import threadpool_limits
    from tissue_contract.observation import Observation

    states = _rollout_states(config, model.gaussian.prior, rng, count)
    estimator = ResidualEstimator(model, config.noise_std)
    base = model.gaussian.prior.belief()
    errors, covs, gauss = [], [], []
    with threadpool_limits(1):
        for s in states:
            idx, pts = observe_batch(s, rng, config.num_observed, config.noise_std)
            for truth, i, p in zip(s, idx, pts):
                est = estimator.estimate_full(Observation(i, p))
                errors.append(est.mesh - truth)
                assert est.covariance is not None  # the residual network always has one
                covs.append(est.covariance)
                gauss.append(condition(base, i, p, config.noise_std).mesh() - truth)
    errors_a, covs_a, gauss_a = np.stack(errors), np.stack(covs), np.stack(gauss)

    def rmse(e: np.ndarray) -> float:
        return float(np.sqrt((e.astype(np.float64) ** 2).sum(-1).mean()))

    return {"errors": errors_a, "covariances": covs_a,
            "coverage": float(inside_ellipse(errors_a, covs_a).mean()),
            "rmse_initial": rmse(errors_a[:count]), "rmse_post": rmse(errors_a[count:]),
            "gauss_initial": rmse(gauss_a[:count]), "gauss_post": rmse(gauss_a[count:])}


TRAINER = Trainer(ResidualConfig, train_residual)
"""``tissue-train --model residual_mlp``."""
