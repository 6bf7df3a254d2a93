"""Property-based fuzzing of every zenoh message decoder (bounded, derandomized; ``bench fuzz`` runs more).

Valid messages of each type with random bytes overwritten (NaN / inf / 1e308 patterns among them), resealed so
the checks behind the CRC are reached, and random bytes: ``decode`` raises nothing but ``MessageError`` (which
receivers count), and nothing it accepts carries a non-finite number or a control character.
"""

from __future__ import annotations

import hypothesis
import pytest
from hypothesis import HealthCheck, given

from bench.fuzz import Tally, carries_non_finite, fuzz_link, mutated_payloads, valid_link_messages
from drone_link.wire.messages import Encoder, EventCode, EventMsg, MessageError, Mode, MsgType, RejectCounter, decode

VALID = valid_link_messages()


@pytest.mark.parametrize("name", sorted(VALID))
def test_decoder_raises_only_message_error_and_accepts_only_finite(name):
    counter = RejectCounter()

    @hypothesis.settings(max_examples=150, derandomize=True, database=None, deadline=None,
                         suppress_health_check=list(HealthCheck))
    @given(mutated_payloads(VALID[name]))
    def check(payload: bytes) -> None:
        try:
            msg = decode(payload, MsgType[name])
        except MessageError as err:
            counter.reject(err)  # what a receiver does: count and carry on
            return
        counter.accept()
        assert not carries_non_finite(msg.body)

    check()
    assert counter.rejected > 0 and sum(counter.as_dict().values()) >= 150


def test_event_text_is_cleaned():
    raw = Encoder(epoch=1).encode(EventMsg(1.0, EventCode.INFO, Mode.HOVER, Mode.HOVER, "ok\x1b[2J\u202e\x00"), 1.0)
    text = decode(raw, MsgType.EVENT).body.text
    assert text == "ok\ufffd[2J\ufffd\ufffd"


def test_fuzz_link_counts_no_escape():
    tally = Tally()
    counts = fuzz_link(50, tally)
    assert set(counts) == {"REF", "STATE", "EVENT", "CMD", "REPLY", "PATH"}
    assert tally.counts["link_accepted"] > 0 and not tally.failures, tally.failures
