"""Wire protocol: round trips, and precise rejection of garbage, old versions, foreign runs."""

from __future__ import annotations

import contextlib

import msgpack
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydantic import ValidationError

from population_store.protocol import (
    MAX_MESSAGE_BYTES,
    VERSION,
    CompleteRequest,
    LeaseRequest,
    ProtocolError,
    RunConfig,
    SubmitRequest,
    check_name,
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
        (msgpack.packb({"v": 1, "run": "r1", "worker": "w"}), "version 1 .* one ateams release"),
        (msgpack.packb({"run": "r1", "worker": "w"}), "unsupported message version None"),
        (msgpack.packb({"v": VERSION, "run": "other", "worker": "w"}), "for run 'other', this is run 'r1'"),
        (msgpack.packb({"v": VERSION, "run": "r1"}), "invalid LeaseRequest: worker: Field required"),
        (msgpack.packb({"v": VERSION, "run": "r1", "worker": "w", "extra": 1}), "extra: Extra inputs"),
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


@pytest.mark.parametrize("name", ["", "a/b", "x*", "a#b", "$v", "a?b", "é", "x" * 65])
def test_names_that_are_not_one_key_chunk_are_refused(name: str) -> None:
    """A run, agent or worker id becomes one chunk of a zenoh key: a '/', a wildcard or an
    empty chunk would make an invalid key or reach other runs' keys."""
    with pytest.raises(ProtocolError, match="String should match pattern"):
        decode(msgpack.packb({"v": VERSION, "run": "r1", "worker": name}), LeaseRequest, run="r1")
    with pytest.raises(ValueError, match="use 1-64 letters"):
        check_name(name, "agent")


def test_good_names_pass() -> None:
    for name in ("r1", "ga-host.example.org-1234", "run_2026.12.16", "x" * 64):
        assert check_name(name) == name
        assert decode(msgpack.packb({"v": VERSION, "run": "r1", "worker": name}), LeaseRequest, run="r1")


def _complete(evaluation: dict) -> bytes:
    return msgpack.packb(
        {"v": VERSION, "run": "r1", "worker": "w", "job_id": 1, "key": "k", "evaluation": evaluation}
    )


GOOD_EVALUATION = {
    "key": "k",
    "params": [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 1.0],
    "feasible": True,
    "objective_min": 3.5,
    "total_time_min": 80.0,
    "dropped": [],
    "routes": [[0, 1, 2]],  # the rest of an evaluation is kept as it came
}


@pytest.mark.parametrize(
    ("change", "needle"),
    [
        ({"feasible": "false"}, "feasible: Input should be a valid boolean"),
        ({"feasible": 0}, "feasible: Input should be a valid boolean"),
        ({"objective_min": float("nan")}, "objective_min: Input should be a finite number"),
        ({"total_time_min": float("inf")}, "total_time_min: Input should be a finite number"),
        ({"params": [1.0] * 6}, "params: List should have at least 7 items"),
        ({"ugv_energy_over_mj": -1.0}, "ugv_energy_over_mj: Input should be greater than or equal to 0"),
        ({"objective_min": None}, "objective_min: Input should be a valid number"),
    ],
)
def test_results_with_bad_ranked_fields_are_refused(change: dict, needle: str) -> None:
    with pytest.raises(ProtocolError, match=needle):
        decode(_complete({**GOOD_EVALUATION, **change}), CompleteRequest, run="r1")


def test_a_good_result_keeps_all_its_fields() -> None:
    req = decode(_complete(GOOD_EVALUATION), CompleteRequest, run="r1")
    assert req.evaluation == GOOD_EVALUATION


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("population_size", 0),
        ("population_size", 1),
        ("rounds", 0),
        ("max_evals", 0),
        ("max_minutes", 0.0),
        ("max_minutes", -1.0),
        ("seed", -1),
        ("lease_s", 0.0),
        ("generations", 0),
    ],
)
def test_run_settings_out_of_range_are_refused(field: str, value: float) -> None:
    """A population of 0 never asks for plans and rounds 0 stops at the first feasible one:
    neither is a run anyone meant, so neither is accepted."""
    with pytest.raises(ValidationError, match=field):
        RunConfig(run="r1", scenario={}, **{field: value})
    assert RunConfig(run="r1", scenario={}).population_size == 30


def test_bus_settings_are_checked_before_connecting(tmp_path) -> None:
    """A missing or malformed zenoh config file and a malformed endpoint are said with what is
    wrong, at once (they were retried as unreachable routers, then shown as Rust errors)."""
    from population_store.bus import BusConfigError, BusOptions

    with pytest.raises(BusConfigError, match="endpoint 'garbage': expected PROTOCOL/ADDRESS:PORT"):
        BusOptions(connect=("garbage",)).config()
    with pytest.raises(BusConfigError, match="does not exist"):
        BusOptions(config_file=tmp_path / "none.json5").config()
    bad = tmp_path / "bad.json5"
    bad.write_text('{ mode: "client", connect: { endpoints: [ "tcp/127.0.0.1:7999" \n')
    with pytest.raises(BusConfigError) as err:
        BusOptions(config_file=bad).config()
    msg = str(err.value)
    assert msg.startswith(f"zenoh config {bad}: line 1, column ") and "\n" not in msg and ".rs:" not in msg
    assert BusOptions(connect=("tcp/127.0.0.1:7447",), listen=("tls/localhost:7448",)).config()


def test_nothing_listens_beyond_loopback_unless_a_config_says_where(tmp_path) -> None:
    """A config file that leaves listen/endpoints out gets the loopback default too (it had
    zenoh's default: a router on every interface); one that sets it keeps its own."""
    import json

    from population_store.bus import DEFAULT_ROUTER, BusOptions

    bare = tmp_path / "bare.json5"
    bare.write_text("{ }")
    own = tmp_path / "own.json5"
    own.write_text('{ listen: { endpoints: ["tcp/0.0.0.0:7999"] } }')

    def listen(opts: BusOptions) -> object:
        return json.loads(opts.config().get_json("listen/endpoints"))

    assert listen(BusOptions(mode="router")) == [DEFAULT_ROUTER]
    assert listen(BusOptions(config_file=bare, mode="router")) == [DEFAULT_ROUTER]
    assert listen(BusOptions(config_file=bare)) == []
    assert listen(BusOptions(config_file=own, mode="router")) == ["tcp/0.0.0.0:7999"]


def test_a_snapshot_of_a_pool_of_thousands_of_plans_is_read() -> None:
    """A run without a destroyer keeps every plan: a snapshot of 5,000 (over 1 MiB) is read
    back (at the 1 MiB limit of other messages nobody could resync), and other messages keep
    that limit."""
    from population_store.protocol import Member, PopulationSnapshot

    members = [
        Member(
            key=f"b1@{i},b2@{i},w10,w20,d1",
            params=[1.0 + i / 1e4, 2.0, 3.0, 4.0, 10.0, 20.0, 1.0],
            feasible=True,
            objective_min=10.0 + i,
            total_time_min=100.0 + i,
            dropped=0,
            ugv_over_mj=0.0,
            agent="ga-1",
            created_s=float(i),
            eval_index=i,
            tie_min=100.0 + i,
        )
        for i in range(5000)
    ]
    data = encode(PopulationSnapshot(run="r1", seq=7, members=members))
    assert len(data) > MAX_MESSAGE_BYTES
    assert len(decode(data, PopulationSnapshot, run="r1").members) == 5000
    with pytest.raises(ProtocolError, match="exceeds"):
        decode(data, LeaseRequest, run="r1")
