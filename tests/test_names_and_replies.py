"""The contract's names (relative, resolved per namespace) and the reset reply codec, no ROS."""
from __future__ import annotations

import pytest

from tissue_sim.codecs import MessageError, ResetReply, decode_reset_reply, encode_reset_reply


def test_reset_reply_round_trip():
    reply = ResetReply(episode=7, stamp=1_765_000_000_123_456_789, seed=3, scenario="beyond_edge",
                       pulls_per_episode=2)
    text = encode_reset_reply(reply)
    assert text == ("episode=7 stamp=1765000000123456789 seed=3 scenario=beyond_edge "
                    "pulls_per_episode=2")
    assert decode_reset_reply(text) == reply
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
