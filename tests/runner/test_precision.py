"""Recording meshes at a stated precision (tissue_runner.precision)."""
from __future__ import annotations

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import PointCloud2

from tissue_contract.codecs import (decode_mesh, decode_mesh_covariance, decode_mesh_modes,
                                    encode_mesh)
from tissue_contract.grid import COLS, REFERENCE, ROWS
from tissue_runner.precision import reduce_precision, reduce_precision_cdr, round_mantissa


def _estimate(rng: np.random.Generator, modes: bool = False) -> PointCloud2:
    state = (REFERENCE + rng.normal(0.0, 0.05, REFERENCE.shape)).astype(np.float32)
    xx, yy = rng.uniform(1e-5, 1e-3, (2, ROWS, COLS))
    xy = rng.uniform(-0.9, 0.9, (ROWS, COLS)) * np.sqrt(xx * yy)
    cov = np.stack([xx, xy, yy], axis=-1).astype(np.float32)
    extra = rng.normal(0.0, 0.01, (4, ROWS, COLS, 2)).astype(np.float32) if modes else None
    return encode_mesh(state, Time(sec=3, nanosec=7), "world", cov, extra)


def test_rounding_keeps_the_stated_relative_error_and_rounds_to_nearest():
    values = np.random.default_rng(0).normal(0.0, 3.0, 100_000).astype(np.float32)
    for keep in (0, 7, 10, 15, 22):
        rounded = round_mantissa(values, keep)
        relative = np.abs(rounded.astype(np.float64) - values) / np.abs(values)
        assert relative.max() <= 2.0 ** -(keep + 1)
        low_bits = rounded.view(np.uint32) & np.uint32((1 << (23 - keep)) - 1)
        assert not low_bits.any()
    assert np.array_equal(round_mantissa(values, 23).view(np.uint32), values.view(np.uint32))
    # 1 + 2^-11 lies halfway between 1 and 1 + 2^-10 at 10 bits: to even (1.0); 1 + 3 * 2^-11
    # lies between 1 + 2^-10 (odd) and 1 + 2^-9: to even again (1 + 2^-9).
    ties = np.array([1 + 2.0**-11, 1 + 3 * 2.0**-11], dtype=np.float32)
    assert round_mantissa(ties, 10).tolist() == [1.0, 1 + 2.0**-9]
    special = np.array([np.inf, -np.inf, np.nan, 0.0, -0.0], dtype=np.float32)
    assert np.array_equal(round_mantissa(special, 3), special, equal_nan=True)
    with pytest.raises(ValueError, match="keep"):
        round_mantissa(values, 24)


def test_a_reduced_estimate_decodes_within_its_bounds_and_keeps_other_fields():
    msg = _estimate(np.random.default_rng(1), modes=True)
    reduced = reduce_precision(msg, 15, 10)
    assert reduced is not msg and reduced.header == msg.header and reduced.fields == msg.fields
    exact, rounded = decode_mesh(msg), decode_mesh(reduced)
    assert 0 < np.abs(rounded - exact).max() <= 2.0**-16 * np.abs(exact).max()
    cov, cov_rounded = decode_mesh_covariance(msg), decode_mesh_covariance(reduced)
    assert cov is not None and cov_rounded is not None
    assert np.all(np.abs(cov_rounded - cov) <= 2.0**-11 * np.abs(cov))
    assert np.array_equal(decode_mesh_modes(reduced), decode_mesh_modes(msg))
    assert reduce_precision(msg, 23, 23) is msg


def test_a_covariance_that_rounding_would_break_stays_exact():
    msg = _estimate(np.random.default_rng(2))
    cov = decode_mesh_covariance(msg)
    assert cov is not None
    # Near the edge of positive semi-definite: at 4 bits yy rounds down to 0.96875 and xy up
    # to 1.0, a negative determinant.
    cov[0, 0] = [1.0, 0.985, 0.98]
    msg = encode_mesh(decode_mesh(msg), msg.header.stamp, "world", cov)
    reduced = decode_mesh_covariance(reduce_precision(msg, 15, 4))  # decodes: still PSD
    assert reduced is not None
    assert np.array_equal(reduced[0, 0], cov[0, 0]) and not np.array_equal(reduced, cov)


def test_the_cdr_fast_path_equals_the_message_path():
    for k, msg in enumerate([_estimate(np.random.default_rng(3)),
                             _estimate(np.random.default_rng(4), modes=True),
                             encode_mesh(REFERENCE + 0.1, Time(sec=1), "world")]):
        data = bytes(serialize_message(msg))
        fast = deserialize_message(reduce_precision_cdr(data, msg, 15 - k, 10), PointCloud2)
        reference = reduce_precision(msg, 15 - k, 10)
        assert bytes(fast.data) == bytes(reference.data) and bytes(fast.data) != bytes(msg.data)
        assert (fast.header, fast.fields, fast.is_dense) == (msg.header, msg.fields, msg.is_dense)


def test_clouds_it_cannot_read_are_recorded_as_received():
    msg = _estimate(np.random.default_rng(5))
    data = bytes(serialize_message(msg))
    short = PointCloud2(header=msg.header, height=msg.height, width=msg.width,
                        fields=msg.fields, point_step=msg.point_step, row_step=msg.row_step)
    short.data = bytes(msg.data)[:-24]
    assert reduce_precision(short, 15, 10) is short
    assert reduce_precision_cdr(data, short, 15, 10) is data
    big = PointCloud2(header=msg.header, height=msg.height, width=msg.width, fields=msg.fields,
                      is_bigendian=True, point_step=msg.point_step, row_step=msg.row_step)
    big.data = msg.data
    assert reduce_precision(big, 15, 10) is big
