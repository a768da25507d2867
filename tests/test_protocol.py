"""Wire protocol: round trips, and precise rejection of garbage, old versions, foreign runs."""

from __future__ import annotations

import contextlib

import msgpack
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from population_store.protocol import (
    MAX_MESSAGE_BYTES,
    LeaseRequest,
    ProtocolError,
    SubmitRequest,
    decode,
    encode,
)


def test_round_trip() -> None:
    msg = SubmitRequest(run="r1", agent="ga-1", kind="ga", candidates=[[1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 1.0]])
    assert decode(encode(msg), SubmitRequest, run="r1") == msg


@pytest.mark.parametrize(
    ("data", "needle"),
    [
        (b"\xc1\xff garbage", "not msgpack"),
        (msgpack.packb([1, 2, 3]), "expected a map"),
        (msgpack.packb({"v": 2, "run": "r1", "worker": "w"}), "unsupported message version 2"),
        (msgpack.packb({"run": "r1", "worker": "w"}), "unsupported message version None"),
        (msgpack.packb({"v": 1, "run": "other", "worker": "w"}), "for run 'other', this is run 'r1'"),
        (msgpack.packb({"v": 1, "run": "r1"}), "invalid LeaseRequest: worker: Field required"),
        (msgpack.packb({"v": 1, "run": "r1", "worker": "w", "extra": 1}), "extra: Extra inputs"),
        (b"\x00" * (MAX_MESSAGE_BYTES + 1), "exceeds"),
    ],
)
def test_rejections_name_the_reason(data: bytes, needle: str) -> None:
    with pytest.raises(ProtocolError, match=needle):
        decode(data, LeaseRequest, run="r1")


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=2000))
def test_fuzzed_bytes_only_ever_raise_protocol_error(data: bytes) -> None:
    with contextlib.suppress(ProtocolError):
        decode(data, SubmitRequest, run="r1")


@settings(max_examples=300, deadline=None)
@given(
    st.dictionaries(
        st.sampled_from(["v", "run", "agent", "kind", "candidates", "x"]),
        st.one_of(st.integers(-(2**63), 2**64 - 1), st.text(max_size=5), st.lists(st.floats(), max_size=3)),
    )
)
def test_fuzzed_maps_only_ever_raise_protocol_error(raw: dict) -> None:
    with contextlib.suppress(ProtocolError):
        decode(msgpack.packb(raw), SubmitRequest, run="r1")
