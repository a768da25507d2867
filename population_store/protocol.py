"""Wire messages: pydantic models with a version field and the run id, encoded with msgpack.

A message that fails to decode or validate raises ProtocolError: the receiver
answers a query with ``reply_err`` and drops a sample with a logged reason.
"""

from __future__ import annotations

import json
from typing import Annotated, Any, Literal, TypeVar

import msgpack
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    StrictBool,
    StringConstraints,
    ValidationError,
    field_validator,
)

# 2: the worker's ``renew`` (a store of version 1 has none). Raised with each change of the
# message set, so that processes of two releases refuse each other at once, saying why.
VERSION = 2
MAX_MESSAGE_BYTES = 1 << 20
M = TypeVar("M", bound=BaseModel)


class ProtocolError(ValueError):
    """A message that is not ours: garbage, wrong version, foreign run, too large."""


NAME_PATTERN = r"^[A-Za-z0-9_.-]{1,64}$"
Name = Annotated[str, StringConstraints(pattern=NAME_PATTERN)]
"""A run, agent or worker id: each becomes one chunk of a zenoh key (``ateams/<run>/evaluated/
<agent>``), where '/', '*', '$', '#', '?' or an empty chunk make an invalid key or a wildcard
that reaches other runs. Checked on arrival: a bad name used to pass until the store put a note
on its key, after the result was recorded, and the error reply then stopped the worker."""


def check_name(value: str, what: str = "run id") -> str:
    """A Name, or a ValueError that says what a valid one is (for the CLI and team files)."""
    import re

    if not re.fullmatch(NAME_PATTERN, value):
        raise ValueError(f"{what} {value!r}: use 1-64 letters, digits, '_', '.' or '-'")
    return value


class Message(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)
    v: Literal[2] = VERSION
    run: Name


class Member(BaseModel):
    """One population member, as the store ranks and publishes it."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    key: str
    params: list[float]
    feasible: bool
    objective_min: float
    total_time_min: float
    dropped: int
    ugv_over_mj: float
    agent: str
    created_s: float  # seconds since the run started
    eval_index: int  # the order in which it was evaluated
    tie_min: float | None = None
    """The ranking's tie-break (inner_solver.tie_break_min); None in a run recorded before it
    was kept, which then ties by T_UGV as it did."""


class ConfigRequest(Message):
    pass


class RunConfig(Message):
    """The run's settings, fixed when it is created; every joining process asks for them."""

    scenario: dict[str, Any]
    # Bounds: a population of 0 never asks the constructor for plans and a run without workers
    # never leases, so neither converges; rounds 0 stops at the first feasible plan.
    population_size: int = Field(30, ge=2)
    rounds: int = Field(5, ge=1)
    patient_kinds: list[Name] = Field(default_factory=lambda: ["sweep"], max_length=16)
    """Agent kinds whose evaluations do not fill the convergence rounds (a plan's evaluation is
    its first asker's; all of a sweep agent's: its dials, scouts and passes): the stop sweep
    works through a member pass by pass, and counted it ended runs in the middle of a pass
    (scenario 2, dev seed 104 and comparison seed 1: converged on the plateau, 23.57 and 23.53).
    The other agents' evaluations end the run; PATIENCE_BOUND times the rounds of every
    evaluation end it too (a team of patient agents alone). ``--patient-kinds`` of ``ateams run``
    and ``ateams store``, ``patient_kinds`` of a team file; [] counts every evaluation, as runs
    recorded before it did."""
    max_evals: int | None = Field(None, ge=1)
    max_minutes: float | None = Field(None, gt=0)
    seed: int = Field(0, ge=0)
    lease_s: float = Field(30.0, gt=0)
    generations: int = Field(11, ge=1)
    """For the GA baseline: how many generations it runs."""
    method: Literal["ateams", "baseline"] = "ateams"
    """Whose run it is: the A-Team's, or the GA baseline's (which does not resume)."""


class SubmitRequest(Message):
    agent: Name
    kind: Name
    candidates: list[list[float]] = Field(max_length=1000)
    priority: int = Field(0, ge=0, le=9)
    """Higher is leased first: an agent that waits on one candidate at a time (the polish)
    would otherwise queue behind every batch."""


class SubmitItem(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)
    key: str | None = None
    error: str | None = None
    member: Member | None = None  # known already: answered from the archive


class SubmitReply(Message):
    items: list[SubmitItem]
    stopped: bool = False


class LeaseRequest(Message):
    worker: Name


class Job(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)
    job_id: int
    key: str
    params: list[float]
    attempt: int


class LeaseReply(Message):
    job: Job | None = None
    stopped: bool = False


class RenewRequest(Message):
    """A worker still solving a job asks to hold it a lease longer, from now."""

    worker: Name
    job_id: int


class RenewReply(Message):
    renewed: bool  # False: the job is not leased to this worker now (done, or leased again)
    stopped: bool = False


class EvaluationSummary(BaseModel):
    """The fields of an evaluation the store ranks by, checked strictly: ``"feasible": "false"``
    read as ``bool`` is True, and a NaN objective, once stored, made the run's database fail to
    load on resume (and ``ateams run`` end without its result). The rest of the evaluation (the
    routes, the timeline) is kept as it came."""

    model_config = ConfigDict(extra="allow", allow_inf_nan=False)
    key: str
    params: list[float] = Field(min_length=7, max_length=7)
    feasible: StrictBool
    objective_min: float
    total_time_min: float
    dropped: list[Any]
    ugv_energy_over_mj: float = Field(0.0, ge=0)
    failed: StrictBool = False
    objective: Literal["gap", "mission_time"] = "gap"
    gap_min: float | None = None


class CompleteRequest(Message):
    worker: Name
    job_id: int
    key: str
    evaluation: dict[str, Any]
    lease_next: bool = False
    """Lease the next job in the same round trip."""

    @field_validator("evaluation")
    @classmethod
    def _summary(cls, ev: dict[str, Any]) -> dict[str, Any]:
        try:
            EvaluationSummary.model_validate(ev)
        except ValidationError as exc:
            e = exc.errors()[0]
            raise ValueError(f"{'.'.join(map(str, e['loc']))}: {e['msg']}") from None
        # The store keeps an evaluation as JSON. Why checked here: msgpack also carries bytes and
        # extension types, and such a field failed the store's write after the result was in
        # its memory (the job done, the best moved): the next commit saved half of it.
        try:
            json.dumps(ev)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"not JSON data: {exc}") from None
        return ev


class CompleteReply(Message):
    accepted: bool
    duplicate: bool = False
    next_job: Job | None = None
    stopped: bool = False


class ResultsRequest(Message):
    keys: list[str] = Field(max_length=1000)


class ResultsReply(Message):
    members: list[Member]


class RemoveRequest(Message):
    agent: Name
    keys: list[str] = Field(max_length=10000)
    reason: str = ""


class RemoveReply(Message):
    removed: int


class StopRequest(Message):
    """Stop the run (asked by a user or by an agent that has finished, like the GA baseline)."""

    agent: Name
    reason: str = Field(min_length=1, max_length=500)


class StopReply(Message):
    stopped: bool
    reason: str


class PopulationRequest(Message):
    pass


class PopulationSnapshot(Message):
    seq: int
    members: list[Member]
    stopped: bool = False
    stop_reason: str | None = None
    history: list[dict[str, Any]] = []
    """Every improvement of the best: t_s, evaluations, objective_min, agent, key."""


class PopulationUpdate(Message):
    seq: int
    added: list[Member] = []
    removed: list[str] = []
    best: Member | None = None


class Evaluated(Message):
    member: Member


class Control(Message):
    action: Literal["stop"]
    reason: str


class Stats(Message):
    elapsed_s: float
    evaluations: int
    queued: int
    in_flight: int
    evals_per_s: float
    population: int
    feasible: int
    best: Member | None = None
    stopped: bool = False
    stop_reason: str | None = None


# A snapshot holds the whole pool and its history: a run without a destroyer keeps every plan
# (about 270 bytes each), and at 1 MiB one of about 3,900 could no longer be read by anyone
# (every agent's resync, a late joiner, `ateams watch`). 64 MiB is about 240,000 plans.
LIMITS: dict[type, int] = {PopulationSnapshot: 64 << 20}


def encode(msg: BaseModel) -> bytes:
    return msgpack.packb(msg.model_dump(mode="json"), use_bin_type=True)


def decode(data: bytes, model: type[M], run: str | None = None) -> M:
    """Decode and validate; raise ProtocolError with the reason."""
    limit = LIMITS.get(model, MAX_MESSAGE_BYTES)
    if len(data) > limit:
        raise ProtocolError(f"message of {len(data)} bytes exceeds {limit}")
    try:
        raw = msgpack.unpackb(data, raw=False)
    except Exception as exc:  # msgpack raises several unrelated types on garbage
        raise ProtocolError(f"not msgpack: {exc}") from None
    if not isinstance(raw, dict):
        raise ProtocolError(f"expected a map, got {type(raw).__name__}")
    if raw.get("v") != VERSION:
        raise ProtocolError(
            f"unsupported message version {raw.get('v')!r} (this is {VERSION}): "
            "a run's processes must all be of one ateams release"
        )
    if run is not None and raw.get("run") != run:
        raise ProtocolError(f"message for run {raw.get('run')!r}, this is run {run!r}")
    try:
        return model.model_validate(raw)
    except ValidationError as exc:
        e = exc.errors()[0]
        raise ProtocolError(f"invalid {model.__name__}: {'.'.join(map(str, e['loc']))}: {e['msg']}") from None
