"""Reading bags fast: cdr.parse reads what rosbags reads, batch_decode decodes what the codecs
decode (the same arrays, the same errors), message by message."""
from __future__ import annotations

import numpy as np
import pytest
from rclpy.serialization import serialize_message

from tissue_record.bag.batch_decode import (decode_mesh_covariances, decode_meshes,
                                            decode_observations)
from tissue_record.bag.cdr import parse
from tissue_record.bag.typestore import TYPESTORE
from tissue_contract.codecs import (MessageError, decode_mesh, decode_mesh_covariance,
                                    decode_observation, encode_mesh, encode_observation,
                                    encode_pull, ns_to_stamp)
from tissue_contract.observation import Observation
from tissue_model.observation import observe
from tissue_model.scenarios import get_scenario, make_episode

CLOUD, PATH = "sensor_msgs/msg/PointCloud2", "nav_msgs/msg/Path"
STATE = make_episode(get_scenario("paper"), 0, 0).state
COV = np.tile(np.array([2e-4, 1e-5, 3e-4], dtype=np.float32), (30, 30, 1))
MODES = np.random.default_rng(1).normal(0, 0.01, (2, 30, 30, 2)).astype(np.float32)


def _header(a, b) -> None:
    assert (a.stamp.sec, a.stamp.nanosec, a.frame_id) == (b.stamp.sec, b.stamp.nanosec, b.frame_id)


@pytest.mark.parametrize("frame", ["", "t", "tissue", "a_longer_frame_id"])
def test_clouds_and_paths_parse_as_rosbags_deserialises_them(frame: str):
    stamp = ns_to_stamp(12 * 10**9 + 345)
    clouds = [encode_mesh(STATE, stamp, frame), encode_mesh(STATE, stamp, frame, COV),
              encode_mesh(STATE, stamp, frame, COV, MODES),
              encode_observation(observe(STATE, np.random.default_rng(0)), stamp, frame)]
    for msg in clouds:
        raw = serialize_message(msg)
        want, got = TYPESTORE.deserialize_cdr(raw, CLOUD), parse(raw, CLOUD)
        _header(got.header, want.header)
        assert (got.height, got.width, got.is_bigendian, got.point_step, got.row_step,
                got.is_dense) == (want.height, want.width, want.is_bigendian, want.point_step,
                                  want.row_step, want.is_dense)
        assert [(f.name, f.offset, f.datatype, f.count) for f in got.fields] == [
            (f.name, f.offset, f.datatype, f.count) for f in want.fields]
        assert bytes(got.data) == bytes(want.data)
    pull = encode_pull(np.array([0.25, 0.5]), np.array([0.3, 0.45]), stamp, frame)
    raw = serialize_message(pull)
    want, got = TYPESTORE.deserialize_cdr(raw, PATH), parse(raw, PATH)
    _header(got.header, want.header)
    assert len(got.poses) == len(want.poses) == 2
    for a, b in zip(got.poses, want.poses):
        _header(a.header, b.header)
        assert (a.pose.position.x, a.pose.position.y, a.pose.position.z) == (
            b.pose.position.x, b.pose.position.y, b.pose.position.z)
        assert a.pose.orientation.w == b.pose.orientation.w


def test_what_parse_does_not_read_is_left_to_rosbags():
    raw = serialize_message(encode_mesh(STATE, ns_to_stamp(1), "tissue"))
    assert parse(raw, "geometry_msgs/msg/PolygonStamped") is None
    assert parse(b"\x01\x00" + raw[2:], CLOUD) is None  # big-endian CDR
    assert parse(raw[:200], CLOUD) is None  # truncated


def _same(got, want) -> None:
    if isinstance(want, MessageError):
        assert isinstance(got, MessageError) and str(got) == str(want)
    elif want is None:
        assert got is None
    elif isinstance(want, np.ndarray):
        assert got.dtype == want.dtype and np.array_equal(got, want)
    else:  # a DecodedObservation
        assert got.dropped == want.dropped
        assert np.array_equal(got.observation.indices, want.observation.indices)
        assert got.observation.indices.dtype == want.observation.indices.dtype
        assert np.array_equal(got.observation.points, want.observation.points)


def _single(decode, msg):
    try:
        return decode(msg)
    except MessageError as err:
        return err


def test_batch_decoding_gives_each_message_what_the_codecs_give_it():
    rng = np.random.default_rng(3)
    meshes = []
    for k in range(6):  # three layouts; good and bad values in each
        state = STATE + np.float32(0.01 * k)
        cov = COV * np.float32(1 + k)
        meshes += [encode_mesh(state, ns_to_stamp(k), "tissue"),
                   encode_mesh(state, ns_to_stamp(k), "tissue", cov),
                   encode_mesh(state, ns_to_stamp(k), "tissue", cov, MODES)]
    bad_value = encode_mesh(STATE, ns_to_stamp(9), "tissue", COV)
    values = np.frombuffer(bad_value.data, dtype="<f4").copy().reshape(900, 6)
    values[7, 0] = np.nan  # a non-finite x
    bad_value.data = values.tobytes()
    not_psd = encode_mesh(STATE, ns_to_stamp(9), "tissue", COV * np.float32(-1))
    flat = encode_mesh(STATE, ns_to_stamp(9), "tissue", COV)
    flat.height, flat.width = 1, 900  # not organised
    # A layout of its own (one mode) whose clouds after the first all have non-finite
    # covariances: nothing left for the bulk value checks.
    one_mode = [encode_mesh(STATE, ns_to_stamp(9), "tissue", COV, MODES[:1]) for _ in range(3)]
    for msg in one_mode[1:]:
        values = np.frombuffer(msg.data, dtype="<f4").copy().reshape(900, 8)
        values[0, 3] = np.inf
        msg.data = values.tobytes()
    meshes += [bad_value, not_psd, flat, *one_mode]
    for decode_all, decode in ((decode_meshes, decode_mesh),
                               (decode_mesh_covariances, decode_mesh_covariance)):
        for got, msg in zip(decode_all(meshes), meshes):
            _same(got, _single(decode, msg))
    clouds = [encode_observation(observe(STATE, rng), ns_to_stamp(k), "tissue") for k in range(5)]
    repeated = Observation(indices=np.array([3, 3, 7], dtype=np.uint32),
                           points=np.zeros((3, 2), dtype=np.float32))
    nan = Observation(indices=np.array([1, 2], dtype=np.uint32),
                      points=np.array([[np.nan, 0.0], [0.1, 0.2]], dtype=np.float32))
    clouds += [encode_observation(o, ns_to_stamp(9), "tissue") for o in (repeated, nan)]
    clouds += [encode_observation(Observation(indices=np.array([5, 900, 901], dtype=np.uint32),
                                              points=np.zeros((3, 2), dtype=np.float32)),
                                  ns_to_stamp(9), "tissue")]
    blind = Observation(indices=np.zeros(0, dtype=np.uint32), points=np.zeros((0, 2), np.float32))
    clouds += [encode_observation(blind, ns_to_stamp(k), "tissue") for k in (10, 11)]  # a layout
    for got, msg in zip(decode_observations(clouds), clouds):
        _same(got, _single(decode_observation, msg))
    # Clouds read from CDR (memoryview data) decode as the message classes do.
    parsed = [parse(serialize_message(m), CLOUD) for m in meshes]
    for got, msg in zip(decode_meshes(parsed), meshes):
        _same(got, _single(decode_mesh, msg))
