"""The codecs' cloud decoders over many messages at once: the same arrays and the same errors
as ``tissue_contract.codecs`` message by message, at a fraction of the cost. No rclpy.

A bag holds thousands of clouds of a handful of layouts (fields, sizes). Clouds of one layout
pass the codecs' structural checks alike, so the checks run on the first cloud of each layout
(with the codec itself, which also gives that cloud's result) and the other clouds' data is
read with one ``np.frombuffer`` per layout; the value checks (finite, positive semi-definite,
valid points) run vectorised with the codecs' own rules (``mesh_values``, ``psd_each``). Any
cloud the vectorised path does not vouch for (a non-finite value, a dropped observation point)
is decoded by the codec alone, so it gets the codec's exact result or ``MessageError``.
"""
from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, TypeVar

import numpy as np

from tissue_contract.codecs import (COVARIANCE_FIELDS, COVARIANCE_TYPES, MESH_FIELDS,
                                    OBSERVATION_FIELDS, DecodedObservation, MessageError,
                                    cloud_records, covariance_values, decode_mesh,
                                    decode_mesh_covariance, decode_observation, mesh_values,
                                    psd_each)
from tissue_contract.grid import DTYPE, NUM_VERTICES
from tissue_contract.observation import Observation


T = TypeVar("T")
Result = T | MessageError
"""A decoded value, or the codec's error for that message."""
UNSURE: Any = object()
"""What a bulk decoder gives for a cloud it does not vouch for (the codec decodes it)."""


def _layout(msg: Any) -> tuple:
    fields = tuple((f.name, int(f.offset), int(f.datatype), int(f.count)) for f in msg.fields)
    return (bool(msg.is_bigendian), int(msg.height), int(msg.width), int(msg.point_step),
            int(msg.row_step), len(msg.data), fields)


def _single(decode: Callable[[Any], T], msg: Any) -> Result[T]:
    try:
        return decode(msg)
    except MessageError as err:
        return err


def _batched(msgs: Sequence[Any], decode: Callable[[Any], T],
             rest: Callable[[Any, list[Any]], list[T]]) -> list[Result[T]]:
    """``decode`` of each message. Per layout the first message goes through ``decode``; if
    it passes, ``rest(first, others)`` decodes the others of its layout in bulk, ``UNSURE``
    where it cannot vouch (those go through ``decode``)."""
    out: list[Result[T]] = [UNSURE] * len(msgs)
    groups: dict[tuple, list[int]] = {}
    for i, msg in enumerate(msgs):
        groups.setdefault(_layout(msg), []).append(i)
    for indices in groups.values():
        first = out[indices[0]] = _single(decode, msgs[indices[0]])
        others = indices[1:]
        bulk: list[T] = [UNSURE] * len(others)
        if others and not isinstance(first, MessageError):
            bulk = rest(msgs[indices[0]], [msgs[i] for i in others])
        for i, value in zip(others, bulk):
            out[i] = _single(decode, msgs[i]) if value is UNSURE else value
    return out


def _records(first: Any, msgs: list[Any], required: dict[str, int]) -> np.ndarray:
    """(N, points) records of clouds with ``first``'s layout, which passed the checks."""
    dtype = cloud_records(first, required, allow_empty=True).dtype
    n = int(first.width) * int(first.height)
    data = b"".join(memoryview(m.data).cast("B") for m in msgs)
    return np.frombuffer(data, dtype=dtype, count=n * len(msgs)).reshape(len(msgs), n)


def _finite_each(values: np.ndarray) -> np.ndarray:
    return np.isfinite(values).reshape(values.shape[0], -1).all(axis=1)


def decode_meshes(msgs: Sequence[Any]) -> list[Result[np.ndarray]]:
    """``decode_mesh`` of each cloud."""
    def rest(first: Any, others: list[Any]) -> list[np.ndarray]:
        meshes = mesh_values(_records(first, others, MESH_FIELDS))
        return [m if ok else UNSURE for m, ok in zip(meshes, _finite_each(meshes))]
    return _batched(msgs, decode_mesh, rest)


def decode_mesh_covariances(msgs: Sequence[Any]) -> list[Result[np.ndarray | None]]:
    """``decode_mesh_covariance`` of each cloud (None: a cloud without covariance fields)."""
    def rest(first: Any, others: list[Any]) -> list[np.ndarray | None]:
        names = {f.name for f in first.fields}
        if not any(n in names for n in COVARIANCE_FIELDS):
            return [None] * len(others)  # decode_mesh_covariance gives None for the layout
        cov = covariance_values(_records(first, others, COVARIANCE_TYPES))
        ok = _finite_each(cov)
        ok[ok] = psd_each(cov[ok])
        return [c if good else UNSURE for c, good in zip(cov, ok)]
    return _batched(msgs, decode_mesh_covariance, rest)


def decode_observations(msgs: Sequence[Any]) -> list[Result[DecodedObservation]]:
    """``decode_observation`` of each cloud; only clouds with nothing to drop (finite points,
    indices in range, no index twice) are decoded in bulk."""
    def rest(first: Any, others: list[Any]) -> list[DecodedObservation]:
        rec = _records(first, others, OBSERVATION_FIELDS)
        points = np.stack([rec["x"], rec["y"]], axis=-1).astype(DTYPE)  # (N, M, 2)
        indices = rec["vertex_index"]
        ordered = np.sort(indices, axis=1)
        clean = (_finite_each(points) & (indices < NUM_VERTICES).all(axis=1)
                 & ~(ordered[:, 1:] == ordered[:, :-1]).any(axis=1))
        return [DecodedObservation(Observation(indices=i.astype(np.uint32), points=p))
                if ok else UNSURE for i, p, ok in zip(indices, points, clean)]
    return _batched(msgs, decode_observation, rest)
