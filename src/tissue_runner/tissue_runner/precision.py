"""Recording estimates at a stated precision: float32 values rounded to fewer mantissa bits.

An estimate's float32 mantissas are close to incompressible: zstd keeps 73% of its bytes.
Rounding each value to ``keep`` of float32's 23 mantissa bits (round half to even on the bit
pattern, so the result is the nearest float32 with that many bits) leaves its low bits zero,
which zstd then squeezes out. The relative error of a value is at most ``2 ** -(keep + 1)``:
with the runner's defaults, 3.8e-6 for positions (17 bits: under 4 micro-units on the unit
sheet, 5,000 times below the sensor's sigma of 0.02) and 0.39% for covariances (7 bits; 0.2% on
a standard deviation). 23 bits records the message unchanged. Only estimates are rounded: the
true mesh is recorded exactly, because exposure is not continuous in the mesh (a fold can flip
cells), and the bag must give back the exposures the run measured. The runner's own metrics
use the messages as received.
"""
from __future__ import annotations

import array

import numpy as np
from sensor_msgs.msg import PointCloud2, PointField

from tissue_contract.codecs import COVARIANCE_FIELDS, psd_vertices


FLOAT32_MANTISSA_BITS = 23
POSITION_FIELDS = ("x", "y", "z")
DEFAULT_POSITION_BITS = 17
DEFAULT_COVARIANCE_BITS = 7


def round_mantissa(values: np.ndarray, keep: int) -> np.ndarray:
    """float32 ``values`` rounded (half to even) to ``keep`` mantissa bits; a new array.

    Infinities and NaNs are returned unchanged; a value may round up to the next power of two
    (the carry goes into the exponent, as it should) or, past float32's largest, to infinity
    only if it was within 2 ** -(keep + 1) of overflowing.
    """
    if not 0 <= keep <= FLOAT32_MANTISSA_BITS:
        raise ValueError(f"keep must be in 0..{FLOAT32_MANTISSA_BITS}, got {keep}")
    values = np.ascontiguousarray(values, dtype=np.float32)
    bits = values.view(np.uint32).copy()
    drop = FLOAT32_MANTISSA_BITS - keep
    if drop == 0:
        return bits.view(np.float32)
    lowest_kept = (bits >> np.uint32(drop)) & np.uint32(1)
    bits += np.uint32((1 << (drop - 1)) - 1)
    bits += lowest_kept
    bits &= np.uint32((0xFFFFFFFF << drop) & 0xFFFFFFFF)
    rounded = bits.view(np.float32)
    if not np.isfinite(values).all():
        rounded = np.where(np.isfinite(values), rounded, values)
    return rounded


def _layout(msg: PointCloud2) -> tuple[list[int], list[int]] | None:
    """The float32 word columns of a cloud's positions and covariances; None when there is
    nothing this module rounds, or the cloud's layout is not one it can read."""
    count, step = int(msg.width) * int(msg.height), int(msg.point_step)
    if msg.is_bigendian or count == 0 or step % 4 or len(msg.data) != count * step:
        return None
    floats = {f.name: f.offset // 4 for f in msg.fields
              if f.datatype == PointField.FLOAT32 and f.count == 1 and f.offset % 4 == 0
              and f.offset + 4 <= step}
    positions = [floats[n] for n in POSITION_FIELDS if n in floats]
    covariances = [floats[n] for n in COVARIANCE_FIELDS if n in floats]
    if len(covariances) != len(COVARIANCE_FIELDS):
        covariances = []
    return (positions, covariances) if positions or covariances else None


def _round_words(words: np.ndarray, positions: list[int], covariances: list[int],
                 position_bits: int, covariance_bits: int) -> None:
    """Round a cloud's float32 words (points, words per point) in place."""
    if positions:
        words[:, positions] = round_mantissa(words[:, positions], position_bits)
    if covariances:
        exact = words[:, covariances]
        rounded = round_mantissa(exact, covariance_bits)
        broken = ~psd_vertices(rounded)
        if broken.any():
            keep_exact = broken & psd_vertices(exact)
            rounded[keep_exact] = exact[keep_exact]
        words[:, covariances] = rounded


def reduce_precision(msg: PointCloud2, position_bits: int, covariance_bits: int) -> PointCloud2:
    """A copy of mesh cloud ``msg`` with its x, y, z rounded to ``position_bits`` and its
    cov_xx, cov_xy, cov_yy to ``covariance_bits`` mantissa bits; other fields bit for bit.

    ``msg`` itself when there is nothing to round (both at 23 bits, a big-endian or
    inconsistent cloud, no float32 position or covariance fields): the recording then holds
    the message as received, and the report's decoder says what is wrong with it. A vertex
    whose rounded covariance would no longer be positive semi-definite keeps its exact one, so
    every recorded covariance the codec accepted still decodes. The reference for
    ``reduce_precision_cdr``.
    """
    layout = _layout(msg)
    if position_bits == covariance_bits == FLOAT32_MANTISSA_BITS or layout is None:
        return msg
    words = np.frombuffer(memoryview(msg.data), dtype="<f4").reshape(
        int(msg.width) * int(msg.height), -1).copy()
    _round_words(words, *layout, position_bits, covariance_bits)
    reduced = PointCloud2(header=msg.header, height=msg.height, width=msg.width,
                          fields=msg.fields, is_bigendian=msg.is_bigendian,
                          point_step=msg.point_step, row_step=msg.row_step,
                          is_dense=msg.is_dense)
    reduced.data = array.array("B")
    reduced.data.frombytes(words.tobytes())
    return reduced


def reduce_precision_cdr(data: bytes, msg: PointCloud2, position_bits: int,
                         covariance_bits: int) -> bytes:
    """``serialize_message(reduce_precision(msg, ...))`` from ``msg``'s own CDR bytes ``data``,
    without building a message: a PointCloud2's CDR ends with its data (a uint32 length, the
    bytes) and the 1-byte ``is_dense``, so the words are rounded where they lie. Falls back to
    the reference when the bytes are not laid out so."""
    layout = _layout(msg)
    if position_bits == covariance_bits == FLOAT32_MANTISSA_BITS or layout is None:
        return data
    size = len(msg.data)
    start = len(data) - 1 - size
    if (start < 4 or int.from_bytes(data[start - 4:start], "little") != size
            or data[-1] != int(bool(msg.is_dense))):
        from rclpy.serialization import serialize_message  # rclpy only on this rare path
        return bytes(serialize_message(reduce_precision(msg, position_bits, covariance_bits)))
    out = bytearray(data)
    words = np.frombuffer(out, dtype="<f4", count=size // 4, offset=start).reshape(
        int(msg.width) * int(msg.height), -1).copy()
    _round_words(words, *layout, position_bits, covariance_bits)
    out[start:start + size] = words.tobytes()
    return bytes(out)
