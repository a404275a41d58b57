"""``tissue-train --model learned`` (the default): fit the PCA and train the learned estimator's MLP
(``learned_mlp``), seeded, on data made on the fly (torch).

1. PCA: ``pca_states`` (5,000) random states from the scenario's generator, K = 12 components.
2. A pool of ``pool_size`` random states, of which ``pool_refresh`` are replaced by fresh ones
   every epoch (states on the fly; generating them is the slow part, ~1.7 ms each).
3. Every step draws a batch of pool states and a *fresh* observation of each (``num_observed``
   vertices, noise ``noise_std``: the simulator's own observation model), encodes it
   (``learned_mlp.encode_batch``), and minimises the geometry-regularised loss (``losses``) of the
   inverse-PCA mesh with Adam and a cosine learning-rate decay.
4. Validation: per-vertex RMSE on ``val_states`` held-out states with fixed observations.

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

import numpy as np
import torch
from torch import nn
from tqdm import tqdm

from tissue_model.observation import NOISE_STD, NUM_OBSERVED, observe_batch
from tissue_model.scenarios import DEFAULT_SCENARIO, get_scenario, sample_states

from ..interface import Trainer
from ..learned_mlp import LearnedInference, LearnedModel, encode_batch, input_scale, num_inputs
from ..pca import MapSolver, PCABasis, fit_pca
from .losses import geometry_regularised_loss

# Independent random streams per purpose, so e.g. a larger pool never changes the validation set.
STREAM_PCA, STREAM_POOL, STREAM_OBSERVATIONS, STREAM_VALIDATION = 101, 102, 103, 104


@dataclass(frozen=True)
class TrainConfig:
    scenario: str = DEFAULT_SCENARIO
    seed: int = 0
    pca_states: int = 5000
    num_components: int = 12
    hidden: int = 256
    map_feature: bool = True
    map_skip: bool = True
    num_observed: int = NUM_OBSERVED
    noise_std: float = NOISE_STD
    smoothness_weight: float = 0.1
    stretch_weight: float = 0.1
    epochs: int = 20
    steps_per_epoch: int = 200
    batch_size: int = 256
    learning_rate: float = 1e-3
    pool_size: int = 12000
    pool_refresh: int = 1000
    val_states: int = 1000
    threads: int = 1
    device: str = "auto"


@dataclass(frozen=True)
class EpochLog:
    epoch: int
    loss: float
    reconstruction: float
    smoothness: float
    stretch: float
    val_rmse: float
    seconds: float


def per_vertex_rmse(estimates: np.ndarray, truths: np.ndarray) -> float:
    """sqrt of the mean over states and vertices of the squared Euclidean vertex error."""
    diff = np.asarray(estimates, np.float64) - np.asarray(truths, np.float64)
    return float(np.sqrt((diff**2).sum(-1).mean()))


class LatentNet(nn.Module):
    """The three-layer MLP; outputs the whitened latent (a correction to the MAP one if
    ``map_skip``). Parameter names are the model file's tensor names (``learned_mlp.LAYERS``)."""

    def __init__(self, config: TrainConfig) -> None:
        super().__init__()
        if config.map_skip and not config.map_feature:
            raise ValueError("map_skip needs map_feature")
        self.map_skip = config.map_skip
        self.num_components = config.num_components
        self.mlp = nn.Sequential(
            nn.Linear(num_inputs(config.num_components, config.map_feature), config.hidden), nn.ReLU(),
            nn.Linear(config.hidden, config.hidden), nn.ReLU(),
            nn.Linear(config.hidden, config.num_components))
        if config.map_skip:
            # Start exactly at the PCA-MAP answer: training learns a correction to it.
            last = self.mlp[4]
            assert isinstance(last, nn.Linear)
            nn.init.zeros_(last.weight)
            nn.init.zeros_(last.bias)

    def forward(self, inputs: torch.Tensor) -> torch.Tensor:
        latent = self.mlp(inputs)
        # With map_feature, the last K inputs are the whitened MAP latent.
        return latent + inputs[:, -self.num_components:] if self.map_skip else latent


class _Encoder:
    """Observations -> network inputs, with the PCA-MAP latent feature when configured."""

    def __init__(self, pca: PCABasis, config: TrainConfig, scale: float) -> None:
        self.pca, self.scale = pca, scale
        self.solver = MapSolver(pca, config.noise_std) if config.map_feature else None

    def __call__(self, indices: np.ndarray, points: np.ndarray) -> np.ndarray:
        latents = self.solver.latent_batch(indices, points) if self.solver else None
        return encode_batch(self.pca, self.scale, indices, points, latents)


def _device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(name)


def train(config: TrainConfig, progress: bool = True,
          log: Callable[[str], None] = lambda line: tqdm.write(line, file=sys.stderr)) -> LearnedModel:
    """Train one model; returns it with the config and the measured figures in ``info``."""
    scenario = get_scenario(config.scenario)
    start = time.perf_counter()
    torch.manual_seed(config.seed)
    torch.set_num_threads(config.threads)
    device = _device(config.device)
    rng = lambda stream: np.random.default_rng([stream, config.seed])  # noqa: E731

    pca = fit_pca(sample_states(scenario, rng(STREAM_PCA), config.pca_states).states,
                  config.num_components)
    log(f"PCA: {config.num_components} components of {config.pca_states} states capture "
        f"{100 * pca.explained_ratio:.1f}% of the variance ({time.perf_counter() - start:.1f}s)")
    scale = input_scale(pca)
    encode = _Encoder(pca, config, scale)

    val_rng = rng(STREAM_VALIDATION)
    val_truth = sample_states(scenario, val_rng, config.val_states).states
    val_observed = observe_batch(val_truth, val_rng, config.num_observed, config.noise_std)
    val_inputs = torch.from_numpy(encode(*val_observed)).to(device)
    # The closed-form baseline on the same validation set: the number the MLP has to beat.
    map_rmse = per_vertex_rmse(
        pca.reconstruct(MapSolver(pca, config.noise_std).latent_batch(*val_observed)), val_truth)
    log(f"validation: {config.val_states} states; pca_map RMSE {map_rmse:.4f}")
    pool_rng, obs_rng = rng(STREAM_POOL), rng(STREAM_OBSERVATIONS)
    pool = sample_states(scenario, pool_rng, config.pool_size).states
    log(f"pool of {config.pool_size} states ready ({time.perf_counter() - start:.1f}s)")

    net = LatentNet(config).to(device)
    mean = torch.from_numpy(pca.mean).to(device)
    # Un-whitening folded into the basis: mesh = mean + u @ (sqrt(var) * components).
    basis = torch.from_numpy(np.sqrt(pca.variances)[:, None] * pca.components).to(device)

    def reconstruct(inputs: torch.Tensor) -> torch.Tensor:
        return (mean + net(inputs) @ basis).reshape(-1, *val_truth.shape[1:])

    optimiser = torch.optim.Adam(net.parameters(), lr=config.learning_rate)
    total_steps = config.epochs * config.steps_per_epoch
    schedule = torch.optim.lr_scheduler.LambdaLR(
        optimiser, lambda step: 0.5 * (1.0 + math.cos(math.pi * min(step, total_steps) / total_steps)))
    history: list[EpochLog] = []
    refresh_at = 0
    for epoch in range(1, config.epochs + 1):
        if epoch > 1 and config.pool_refresh:
            # Replace the oldest states with fresh ones (a ring over the pool).
            fresh = sample_states(scenario, pool_rng, config.pool_refresh).states
            slots = (refresh_at + np.arange(config.pool_refresh)) % config.pool_size
            pool[slots] = fresh
            refresh_at = int(slots[-1] + 1) % config.pool_size
        net.train()
        sums = np.zeros(4)
        steps = tqdm(range(config.steps_per_epoch), desc=f"epoch {epoch}/{config.epochs}",
                     leave=False, disable=not progress, file=sys.stderr)
        for _ in steps:
            truth = pool[obs_rng.integers(0, config.pool_size, size=config.batch_size)]
            inputs = torch.from_numpy(encode(*observe_batch(truth, obs_rng, config.num_observed,
                                                            config.noise_std))).to(device)
            terms = geometry_regularised_loss(reconstruct(inputs), torch.from_numpy(truth).to(device),
                                              config.smoothness_weight, config.stretch_weight)
            optimiser.zero_grad(set_to_none=True)
            terms.total.backward()
            optimiser.step()
            schedule.step()
            sums += [terms.total.item(), terms.reconstruction.item(), terms.smoothness.item(),
                     terms.stretch.item()]
            steps.set_postfix(loss=f"{terms.total.item():.3e}", refresh=False)
        net.eval()
        with torch.no_grad():
            val_rmse = per_vertex_rmse(reconstruct(val_inputs).cpu().numpy(), val_truth)
        mean_terms = sums / config.steps_per_epoch
        loss, recon, smooth, stretch = (float(v) for v in mean_terms)
        entry = EpochLog(epoch, loss, recon, smooth, stretch, val_rmse, time.perf_counter() - start)
        history.append(entry)
        log(f"epoch {epoch:3d}  loss {entry.loss:.3e}  recon {entry.reconstruction:.3e}  "
            f"smooth {entry.smoothness:.3e}  stretch {entry.stretch:.3e}  "
            f"val RMSE {entry.val_rmse:.4f}  ({entry.seconds:.0f}s)")

    weights = {name: value.detach().cpu().numpy() for name, value in net.state_dict().items()}
    model = LearnedModel(pca=pca, weights=weights,
                         config={**dataclasses.asdict(config), "input_scale": scale}, info={})
    # The figure that ships: validation through the numpy inference the estimator really runs.
    inference = LearnedInference(model)
    shipped = np.stack([pca.reconstruct(inference.latent(i, p))[0] for i, p in zip(*val_observed)])
    info = {"val_rmse": per_vertex_rmse(shipped, val_truth),
            "val_rmse_torch": history[-1].val_rmse if history else float("nan"),
            "val_rmse_pca_map": map_rmse,
            "train_seconds": round(time.perf_counter() - start, 1),
            "explained_ratio": pca.explained_ratio, "device": str(device),
            "threads": config.threads, "torch": torch.__version__,
            "history": [dataclasses.asdict(h) for h in history]}
    log(f"done: validation RMSE {info['val_rmse']:.5f} (pca_map {map_rmse:.5f}), "
        f"{info['train_seconds']:.0f}s")
    return dataclasses.replace(model, info=info)


TRAINER = Trainer(TrainConfig, train)
"""``tissue-train --model learned``."""
