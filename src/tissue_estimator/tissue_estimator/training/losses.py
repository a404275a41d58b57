"""The paper's training objective on batches of meshes (torch, no ROS).

For a reconstructed mesh ``X_hat`` and the true mesh ``X``, both (B, ROWS, COLS, 2):

- ``reconstruction``: ``1/(HW) sum_ij ||X_hat_ij - X_ij||^2`` (per-vertex squared Euclidean error,
  averaged over vertices and the batch);
- ``smoothness``: ``1/N_nbr sum_{(ij)~(i'j')} ||X_hat_ij - X_hat_i'j'||^2`` over the horizontal
  and vertical neighbour pairs (N_nbr = 2 * 30 * 29 = 1740);
- ``stretch``: mean over the same edges of ``(|e_hat| - |e_ref|)^2``, the squared deviation of each
  reconstructed edge length from its length in the undeformed reference grid.

``total = reconstruction + 0.1 smoothness + 0.1 stretch`` (the paper's lambda_s = lambda_e = 0.1).
"""
from __future__ import annotations

from dataclasses import dataclass

import torch

from tissue_contract.grid import REFERENCE

SMOOTHNESS_WEIGHT = 0.1
STRETCH_WEIGHT = 0.1

# sqrt has an infinite slope at 0; a collapsed edge must not give a NaN gradient.
_LENGTH_EPS = 1e-12


def squared_edge_lengths(mesh: torch.Tensor) -> torch.Tensor:
    """Squared lengths of the horizontal then vertical edges: (B, R, C, 2) -> (B, 1740)."""
    horizontal = mesh[:, :, 1:, :] - mesh[:, :, :-1, :]
    vertical = mesh[:, 1:, :, :] - mesh[:, :-1, :, :]
    return torch.cat([(horizontal**2).sum(-1).flatten(1), (vertical**2).sum(-1).flatten(1)], 1)


_REFERENCE_LENGTHS = squared_edge_lengths(torch.from_numpy(REFERENCE.copy())[None]).sqrt()


def reconstruction_loss(pred: torch.Tensor, true: torch.Tensor) -> torch.Tensor:
    return ((pred - true) ** 2).sum(-1).mean()


def smoothness_loss(pred: torch.Tensor) -> torch.Tensor:
    return squared_edge_lengths(pred).mean()


def stretch_loss(pred: torch.Tensor) -> torch.Tensor:
    lengths = torch.sqrt(squared_edge_lengths(pred) + _LENGTH_EPS)
    return ((lengths - _REFERENCE_LENGTHS.to(lengths)) ** 2).mean()


@dataclass
class LossTerms:
    total: torch.Tensor
    reconstruction: torch.Tensor
    smoothness: torch.Tensor
    stretch: torch.Tensor


def geometry_regularised_loss(pred: torch.Tensor, true: torch.Tensor,
                              smoothness_weight: float = SMOOTHNESS_WEIGHT,
                              stretch_weight: float = STRETCH_WEIGHT) -> LossTerms:
    """The training objective and its terms, for logging."""
    recon = reconstruction_loss(pred, true)
    smooth = smoothness_loss(pred)
    stretch = stretch_loss(pred)
    return LossTerms(total=recon + smoothness_weight * smooth + stretch_weight * stretch,
                     reconstruction=recon, smoothness=smooth, stretch=stretch)
