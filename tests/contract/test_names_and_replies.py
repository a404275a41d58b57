"""The contract's names (relative, resolved per namespace) and the reset reply codec, no ROS."""
from __future__ import annotations

import pytest

from tissue_contract import topics
from tissue_contract.codecs import MessageError, ResetReply, decode_reset_reply, encode_reset_reply


def test_reset_reply_round_trip():
    reply = ResetReply(episode=7, stamp=1_765_000_000_123_456_789, seed=3, scenario="beyond_edge",
                       pulls_per_episode=2)
    text = encode_reset_reply(reply)
    assert text == ("episode=7 stamp=1765000000123456789 seed=3 scenario=beyond_edge "
                    "pulls_per_episode=2 frames_per_step=1")
    assert decode_reset_reply(text) == reply
    # A simulator from before frames answers without frames_per_step: one frame.
    assert decode_reset_reply(text.replace(" frames_per_step=1", "")) == reply
    assert decode_reset_reply(text.replace("=1", "=4")).frames_per_step == 4
    # Words it does not know are ignored (a simulator may add fields), order does not matter.
    assert decode_reset_reply("extra=1 " + " ".join(reversed(text.split()))) == reply


@pytest.mark.parametrize("text, reason", [
    ("", "lacks episode, stamp, seed, scenario, pulls_per_episode"),
    ("episode=0 stamp=5 seed=0 scenario=paper", "lacks pulls_per_episode"),
    ("episode=0 stamp=five seed=0 scenario=paper pulls_per_episode=1", "stamp='five' is not an integer"),
    ("ok", "lacks episode"),
])
def test_malformed_reset_replies_are_named(text, reason):
    with pytest.raises(MessageError, match=reason):
        decode_reset_reply(text)


def test_a_scenario_that_is_not_one_word_cannot_be_encoded():
    with pytest.raises(MessageError, match="one word"):
        encode_reset_reply(ResetReply(0, 1, 0, "two words", 1))
def test_names_are_relative_and_resolve_per_namespace():
    for name in topics.CONTRACT_NAMES:
        assert not name.startswith("/") and name.startswith("tissue/")
    assert topics.resolve(topics.MESH_TRUE_TOPIC) == "/tissue/mesh_true"
    assert topics.resolve(topics.MESH_TRUE_TOPIC, "/left_arm") == "/left_arm/tissue/mesh_true"
    assert topics.resolve(topics.RESET_SERVICE, "/a/b/") == "/a/b/tissue/reset"
    assert topics.resolve("/camera/points", "/a") == "/camera/points"  # absolute names stay
    assert topics.contract_name("/left_arm/tissue/mesh_true") == topics.MESH_TRUE_TOPIC
    assert topics.contract_name("/tissue/observation") == topics.OBSERVATION_TOPIC
    assert topics.contract_name("/tissue/observation_raw") is None
    assert topics.contract_name("/camera/points") is None
