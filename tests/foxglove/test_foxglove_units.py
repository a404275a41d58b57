"""tissue_foxglove without a graph: the channels are the contract's topics with their full
ros2msg definitions, the client demand and SDK notice bookkeeping, the protocol client's frame
parsing and decoding."""
from __future__ import annotations

import pytest

import json
import logging
import re
import struct

import numpy as np
from rclpy.serialization import serialize_message

from conftest import REPO

from tissue_contract import topics
from tissue_contract.codecs import encode_mesh, encode_pull, ns_to_stamp
from tissue_foxglove.channels import (CONTRACT_CHANNELS, LATCHED, MESSAGE_ENCODING, SCHEMA_ENCODING,
                                      SENSOR_DATA, channel_for, message_definition)
from tissue_foxglove.demand import (INVALID_MESSAGE, OUTBOX_FULL, Demand, SdkNotices, Traffic,
                                    notice_kind)
from tissue_foxglove.wsclient import Decoder, MessageData, parse_binary


SEPARATOR = "=" * 80


def test_every_contract_topic_is_a_channel_of_the_type_the_nodes_use():
    from tissue_runner.intake import SUBSCRIBED

    names = [spec.name for spec in CONTRACT_CHANNELS]
    assert sorted(names) == sorted(n for n in topics.CONTRACT_NAMES if n != topics.RESET_SERVICE)
    used = {name: f"{cls.__module__.split('.')[0]}/msg/{cls.__name__}"
            for name, (cls, _) in SUBSCRIBED.items()}
    used[topics.MARKERS_TOPIC] = "visualization_msgs/msg/MarkerArray"
    assert {spec.name: spec.msgtype for spec in CONTRACT_CHANNELS} == used
    kinds = {spec.name: spec.qos for spec in CONTRACT_CHANNELS}
    assert kinds[topics.TARGET_TOPIC] == LATCHED and kinds[topics.OBSERVATION_TOPIC] == SENSOR_DATA
    assert (MESSAGE_ENCODING, SCHEMA_ENCODING) == ("cdr", "ros2msg")
    assert channel_for("/left_arm/tissue/markers").name == topics.MARKERS_TOPIC
    assert channel_for("/tissue/reset") is None and channel_for("/other") is None


def test_schemas_are_the_full_concatenated_definitions_rosbag2_writes():
    from rosbags.typesys import Stores, get_typestore

    text = message_definition("nav_msgs/msg/Path")
    main, *deps = text.split(SEPARATOR + "\n")
    assert main.splitlines() == ["std_msgs/Header header", "geometry_msgs/PoseStamped[] poses"]
    named = [d.splitlines()[0] for d in deps]
    assert {"MSG: std_msgs/Header", "MSG: builtin_interfaces/Time", "MSG: geometry_msgs/PoseStamped",
            "MSG: geometry_msgs/Pose", "MSG: geometry_msgs/Point",
            "MSG: geometry_msgs/Quaternion"} == set(named)
    store = get_typestore(Stores.ROS2_JAZZY)
    for spec in CONTRACT_CHANNELS:
        assert spec.schema_data() == store.generate_msgdef(spec.msgtype, ros_version=2)[0].encode()
    markers = message_definition("visualization_msgs/msg/MarkerArray")
    assert "int32 LINE_LIST=5" in markers and "MSG: visualization_msgs/Marker" in markers


def test_a_payload_decodes_with_the_advertised_schema_as_foxglove_would():
    mesh = np.random.default_rng(0).random((30, 30, 2))
    msg = encode_mesh(mesh, ns_to_stamp(1_234_567_890_123), topics.FRAME_ID)
    spec = channel_for(topics.MESH_ESTIMATE_TOPIC)
    assert spec is not None
    channel = {"topic": "/tissue/mesh_estimate", "encoding": "cdr", "schemaEncoding": "ros2msg",
               "schemaName": spec.schema_name, "schema": spec.schema_data().decode()}
    decoded = Decoder(channel).decode(serialize_message(msg))
    assert (decoded.height * decoded.width, decoded.header.frame_id) == (900, "tissue")
    assert (decoded.header.stamp.sec, decoded.header.stamp.nanosec) == (1234, 567_890_123)
    xyz = np.frombuffer(decoded.data.tobytes(), "<f4").reshape(900, -1)[:, :2]
    assert np.allclose(xyz, mesh.reshape(900, 2), atol=1e-6)
    pull = encode_pull(np.array([0.2, 0.3]), np.array([0.25, 0.5]), ns_to_stamp(5), "tissue")
    path = Decoder({**channel, "schemaName": "nav_msgs/msg/Path",
                    "schema": message_definition("nav_msgs/msg/Path")}).decode(serialize_message(pull))
    assert (path.poses[-1].pose.position.x, path.poses[-1].pose.position.y) == (0.25, 0.5)


def test_message_data_frames_are_opcode_1_subscription_u32_log_time_u64():
    frame = struct.pack("<BIQ", 1, 7, 1_700_000_000_123_456_789) + b"payload"
    assert parse_binary(frame) == MessageData(7, 1_700_000_000_123_456_789, b"payload")
    assert parse_binary(b"\x02" + frame[1:]) is None  # another opcode (Time)
    assert parse_binary(b"\x01\x00") is None  # cut short


def test_demand_counts_watchers_per_channel_across_clients():
    demand = Demand()
    assert demand.subscribe(1, 10) is True
    assert demand.subscribe(2, 10) is False and demand.subscribe(2, 11) is True
    assert demand.watched() == {10, 11} and demand.watchers(10) == 2
    assert demand.unsubscribe(1, 10) is False  # client 2 still watches
    assert demand.unsubscribe(2, 10) is True and demand.unsubscribe(2, 11) is True
    assert demand.watched() == set() and demand.clients() == set()
    assert demand.unsubscribe(3, 99) is True  # an unknown pair is harmless


def test_traffic_summarises_what_was_forwarded_since_the_last_look():
    traffic = Traffic()
    assert traffic.take() is None
    traffic.add("/tissue/observation", 788)
    traffic.add("/tissue/observation", 788)
    traffic.add("/tissue/markers", 168_157)
    assert traffic.take() == "forwarded /tissue/markers 1, /tissue/observation 2 (0.2 MB)"
    assert traffic.take() is None and traffic.total_messages == 3


def test_sdk_notices_are_counted_and_junk_warnings_rate_limited():
    assert notice_kind("outbox for client 127.0.0.1:5000 full") == OUTBOX_FULL
    assert notice_kind("Invalid message from 127.0.0.1:5000: Unknown binary opcode 153") == INVALID_MESSAGE
    infos: list[str] = []
    warnings: list[str] = []
    handler = SdkNotices.install(infos.append, warnings.append, logger_name="test_sdk_notices")
    try:
        sdk = logging.getLogger("test_sdk_notices.websocket")
        sdk.info("Registered client 127.0.0.1:1")
        for _ in range(50):
            sdk.error("Invalid message from 127.0.0.1:1: expected ident at line 1 column 2")
        sdk.info("outbox for client 127.0.0.1:1 full")
    finally:
        handler.uninstall(logger_name="test_sdk_notices")
    assert handler.counts == {OUTBOX_FULL: 1, INVALID_MESSAGE: 50, "other": 1}
    assert infos == ["foxglove sdk: Registered client 127.0.0.1:1"]
    assert len(warnings) == 2 and "oldest queued messages are dropped" in warnings[1]


def _field_path_exists(msgtype: str, path: str) -> bool:
    """``poses[0].pose.position.x`` names a field of ``msgtype`` (a rosbags type name)."""
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    parts = path.split(".")
    for i, part in enumerate(parts):
        fields = dict(store.fielddefs[msgtype][1])
        name = re.sub(r"\[\d+\]$", "", part)
        if name not in fields:
            return False
        kind, detail = fields[name]
        if kind.name in ("SEQUENCE", "ARRAY"):
            kind, detail = detail[0]
        if kind.name == "NAME":
            msgtype = detail
        elif i < len(parts) - 1:  # a base type has no fields to go on with
            return False
    return True


def test_the_saved_layout_shows_the_contract_topics_in_frame_tissue():
    layout = json.loads((REPO / "docs" / "foxglove_layout.json").read_text())
    panels = layout["configById"]
    three_d = panels["3D!tissue"]
    # The keys Studio 1.48's 3D panel reads (panels/ThreeDeeRender/Renderer.js): in follow-pose
    # the camera looks at targetOffset in the followed frame, here the sheet's centre.
    assert (three_d["followTf"], three_d["followMode"]) == ("tissue", "follow-pose")
    assert three_d["cameraState"]["targetOffset"][:2] == [0.5, 0.55]
    assert three_d["scene"]["transforms"]["showLabel"] is False  # no frame name over the sheet
    assert "transforms" not in three_d and "followTfFrame" not in three_d  # keys Studio ignores
    channels = {f"/{spec.name}": spec.msgtype for spec in CONTRACT_CHANNELS}
    shown = {t for t, cfg in three_d["topics"].items() if cfg["visible"]}
    assert set(three_d["topics"]) <= set(channels)
    assert {"/tissue/markers", "/tissue/mesh_true", "/tissue/mesh_estimate", "/tissue/target",
            "/tissue/pull_command"} <= shown
    assert three_d["topics"]["/tissue/mesh_estimate"]["colorField"] == "cov_yy"  # uncertainty
    paths = [p["value"] for p in panels["Plot!pull"]["paths"]]
    paths.append(panels["RawMessages!diagnostics"]["topicPath"])
    for path in paths:
        topic = next(t for t in channels if path.startswith(t + "."))
        assert _field_path_exists(channels[topic], path[len(topic) + 1:]), path
    assert not _field_path_exists("nav_msgs/msg/Path", "poses[0].pose.position.w")
    # Every panel is placed in the layout tree.
    placed: list[str] = []

    def walk(node: object) -> None:
        if isinstance(node, str):
            placed.append(node)
        else:
            walk(node["first"])  # type: ignore[index]
            walk(node["second"])  # type: ignore[index]

    walk(layout["layout"])
    assert sorted(placed) == sorted(panels)


@pytest.mark.graph
def test_the_pure_modules_import_without_rclpy():
    from fixtures.fresh_interpreter import loaded_after_importing

    loaded = loaded_after_importing(["tissue_foxglove.channels", "tissue_foxglove.demand",
                                      "tissue_foxglove.relay", "tissue_foxglove.wsclient"])
    assert not [m for m in loaded if m == "rclpy" or m.startswith("rclpy.")]
    assert not [m for m in loaded if m.split(".")[0] in ("tissue_runner", "tissue_sim")]
