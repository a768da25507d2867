"""The worker's lease keeper on its own (no bus): when it renews, and when it stops."""

from __future__ import annotations

import pytest

import agents.lease_keeper as lk
from agents.lease_keeper import LeaseKeeper
from tests.helpers import wait_for


class Renewals:
    """A store's renew as the keeper sees it: the job of each call, in order."""

    def __init__(self, answer: bool = True) -> None:
        self.answer, self.calls = answer, []

    def __call__(self, job_id: int) -> bool:
        self.calls.append(job_id)
        return self.answer


def test_a_held_job_is_renewed_while_held_and_then_the_next() -> None:
    """Renewals come from one thread, one at a time: the first job's all come before the
    second's, and once it is let go it is not asked for again."""
    store = Renewals()
    keeper = LeaseKeeper(store, every_s=0.05)
    try:
        for job in (7, 8):
            with keeper.holding(job):
                wait_for(lambda job=job: store.calls.count(job) >= 3, 10, f"job {job} renewed")
    finally:
        keeper.close()
    first_8 = store.calls.index(8)
    assert set(store.calls[:first_8]) == {7} and set(store.calls[first_8:]) == {8}, store.calls


def test_a_refused_renewal_is_not_asked_again() -> None:
    store = Renewals(answer=False)
    keeper = LeaseKeeper(store, every_s=0.02)
    try:
        with keeper.holding(3):
            wait_for(lambda: keeper._given_up, 10, "the keeper to give the job up")
            calls = len(store.calls)
    finally:
        keeper.close()
    assert calls == 1


def test_a_job_held_too_long_is_left_to_its_lease(monkeypatch: pytest.MonkeyPatch) -> None:
    """A hung solve must still lose its job: renewals end after MAX_HOLD_S."""
    monkeypatch.setattr(lk, "MAX_HOLD_S", 1.0)
    store = Renewals()
    keeper = LeaseKeeper(store, every_s=0.05)
    try:
        with keeper.holding(4):
            wait_for(lambda: keeper._given_up, 10, "the keeper to give the job up")
    finally:
        keeper.close()
    assert 1 <= len(store.calls) <= 1.0 / 0.05 + 1
