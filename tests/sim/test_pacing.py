"""The simulator's lockstep pacing (tissue_sim.pacing), without ROS: frames at most
FRAMES_IN_FLIGHT ahead of their estimates, a stalled state given up on, stamps read from CDR."""
from __future__ import annotations

from rclpy.serialization import serialize_message
from sensor_msgs.msg import PointCloud2

from tissue_contract.codecs import ns_to_stamp
from tissue_sim.pacing import FRAMES_IN_FLIGHT, FrameClock, header_stamp


def test_an_estimates_stamp_is_read_from_its_cdr_bytes():
    stamp = 1_798_176_690_141_098_962
    msg = PointCloud2()
    msg.header.stamp = ns_to_stamp(stamp)
    assert header_stamp(serialize_message(msg)) == stamp
    assert header_stamp(b"\x00\x01\x00\x00") is None  # too short
    big_endian = b"\x00\x00\x00\x00" + bytes(8)
    assert header_stamp(big_endian) is None


def test_frames_go_out_at_most_frames_in_flight_ahead_until_the_state_has_k():
    clock, k = FrameClock(), 5
    stamp = 100
    while clock.due(k):
        clock.published(stamp, 0.0)
        stamp += 1
    assert clock.count == FRAMES_IN_FLIGHT and clock.in_flight == FRAMES_IN_FLIGHT
    assert clock.first == 100 and clock.holds(102) and not clock.holds(103)
    assert clock.estimated(100, 0.1) and not clock.estimated(100, 0.1)  # once each
    assert not clock.estimated(99, 0.1)  # not this state's
    assert clock.due(k)
    clock.published(103, 0.2)
    assert not clock.due(k)
    for s in (101, 102, 103):
        clock.estimated(s, 0.3)
    clock.published(104, 0.4)
    assert clock.count == k and not clock.due(k)


def test_a_stalled_state_is_given_up_on_and_the_next_frames_go():
    clock, k = FrameClock(), 6
    for s in range(FRAMES_IN_FLIGHT):
        clock.published(s, 1.0)
    assert not clock.due(k) and not clock.stalled(k, 2.0, 2.5)
    assert clock.stalled(k, 2.0, 3.5)
    clock.give_up()
    assert clock.due(k)
    clock.new_state()
    assert clock.count == 0 and clock.first is None and not clock.stalled(k, 2.0, 99.0)
