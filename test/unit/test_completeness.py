"""Per-step completeness: what a recording holds per trial against what its summaries imply."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from sutton_rl import contract
from sutton_rl.core import records
from sutton_rl.mcap.completeness import StepLedger, run_steps_from_keys, step_key


def _state(k: int, t: int) -> bytes:
    return contract.encode_multiarray(np.array([k, t, 0, -1 if t == 0 else 1, 0.5, 0.0]))


def _reward(k: int, t: int) -> bytes:
    return contract.encode_multiarray(np.array([k, t, -1.0]))


def _action(k: int, t: int) -> bytes:
    return contract.encode_multiarray(np.array([k, t, 2]), dtype="<i8")


def _trial(ledger: StepLedger, k: int, steps: int, drop: frozenset[tuple[str, int]] = frozenset()) -> None:
    """What a lock-step pair's trial ``k`` of ``steps`` steps puts on the wire, minus ``drop``."""
    for t in range(steps + 1):
        if t and ("reward", t) not in drop:
            ledger.saw_step("reward", _reward(k, t))
        if ("state", t) not in drop:
            ledger.saw_step("state", _state(k, t))
        if t < steps and ("action", t) not in drop:
            ledger.saw_step("action", _action(k, t))


def test_step_key_reads_trial_and_step_of_each_topic():
    assert step_key("state", _state(7, 12)) == (7, 12)
    assert step_key("reward", _reward(7, 12)) == (7, 12)
    assert step_key("action", _action(7, 12)) == (7, 12)
    assert step_key("state", b"\x00\x01\x00\x00junk") is None
    assert step_key("state", contract.encode_multiarray(np.array([np.nan, 1.0]))) is None
    assert step_key("state", contract.encode_multiarray(np.array([1.0, 1e12]))) is None  # no huge allocation
    # A layout with dims takes the slow path and gives the same key.
    assert step_key("state", contract.encode_multiarray(np.array([3.0, 4.0]), (("x", 2, 2),))) == (3, 4)


def test_implied_steps_per_topic():
    assert list(contract.implied_steps("state", 3)) == [0, 1, 2, 3]
    assert list(contract.implied_steps("reward", 3)) == [1, 2, 3]
    assert list(contract.implied_steps("action", 3)) == [0, 1, 2]
    assert list(contract.implied_steps("state", 0)) == [0]
    with pytest.raises(ValueError, match="per-step"):
        contract.implied_steps("trial_summary", 3)


def test_complete_trials_count_every_message_once():
    ledger = StepLedger()
    _trial(ledger, 0, 5)
    ledger.saw_step("action", _action(0, 4))  # a resend: the same key, not counted twice
    ledger.saw_step("state", _state(0, 5))  # a republished reply
    ledger.saw_summary(records.summary_array(0, 0, 5, -5.0, 1, 0, 0, 0))
    run = ledger.run(0)
    (t,) = run.trials
    assert (t.state, t.state_implied, t.reward, t.reward_implied, t.action, t.action_implied) == (6, 6, 5, 5, 5, 5)
    assert run.missing == 0 and "none missing" in run.describe()


def test_losses_are_counted_per_trial_and_topic():
    ledger = StepLedger()
    _trial(ledger, 0, 4)
    _trial(ledger, 1, 6, frozenset({("state", 0), ("state", 3), ("reward", 6), ("action", 2)}))
    for k, steps in ((0, 4), (1, 6)):
        ledger.saw_summary(records.summary_array(0, k, steps, -steps, 1, 0, k, 0))
    run = ledger.run(0)
    assert [t.missing for t in run.trials] == [0, 4]
    assert run.trials[1].row() == [1, 1, 5, 7, 5, 6, 5, 6]
    assert run.by_topic() == {"state": (10, 12), "reward": (9, 10), "action": (9, 10)}
    assert "4 MISSING in 1 trials" in run.describe() and "trial 1: 4 missing (5/7 states)" in run.describe()


def test_messages_no_summary_implies_are_not_counted():
    """A real-time plant steps on after the learner truncated its trial; an aborted trial's last action."""
    ledger = StepLedger()
    _trial(ledger, 0, 8)  # the plant went to 8 steps
    ledger.saw_summary(records.summary_array(0, 0, 5, -5.0, 2, 0, 0, 0))  # the learner took 5
    (t,) = ledger.run(0).trials
    assert (t.recorded, t.implied) == (16, 16)


def test_a_trial_that_never_began_implies_nothing():
    ledger = StepLedger()
    ledger.saw_summary(records.summary_array(0, 0, 0, 0.0, 3, 0, contract.NO_PLANT_TRIAL, 0))
    (t,) = ledger.run(0).trials
    assert (t.plant_trial, t.recorded, t.implied) == (-1, 0, 0)


def test_a_reseeded_plant_starts_a_new_epoch():
    """Two runs of one trial each on a plant reseeded between them: both are plant trial 0."""
    ledger = StepLedger()
    _trial(ledger, 0, 3)
    ledger.saw_summary(records.summary_array(0, 0, 3, -3.0, 1, 0, 0, 0))
    _trial(ledger, 0, 5, frozenset({("reward", 2)}))
    ledger.saw_summary(records.summary_array(1, 0, 5, -5.0, 1, 0, 0, 0))
    assert [t.missing for t in ledger.run(0).trials] == [0]
    assert [(t.recorded, t.implied) for t in ledger.run(1).trials] == [(15, 16)]


def test_a_repeated_summary_counts_once():
    ledger = StepLedger()
    _trial(ledger, 0, 2)
    s = records.summary_array(0, 0, 2, -2.0, 1, 0, 0, 0)
    ledger.saw_summary(s)
    ledger.saw_summary(s)
    ledger.saw_summary(np.zeros(3))  # not a summary of this contract: ignored
    assert len(ledger.run(0).trials) == 1


def test_metadata_keys_round_trip():
    ledger = StepLedger()
    _trial(ledger, 0, 3, frozenset({("state", 1)}))
    ledger.saw_summary(records.summary_array(2, 0, 3, -3.0, 1, 0, 0, 0))
    run = ledger.run(2)
    keys = run.keys()
    assert keys[contract.STEP_RECORDED_KEY] == "9" and keys[contract.STEP_IMPLIED_KEY] == "10"
    assert json.loads(keys[contract.STEP_COUNTS_KEY])["columns"] == list(contract.STEP_COUNT_COLUMNS)
    assert run_steps_from_keys(2, keys) == run
    assert run_steps_from_keys(2, {}) is None
    with pytest.raises(ValueError, match="columns"):
        run_steps_from_keys(2, {contract.STEP_COUNTS_KEY: json.dumps({"columns": ["x"], "rows": []})})
    with pytest.raises(ValueError, match="JSON"):
        run_steps_from_keys(2, {contract.STEP_COUNTS_KEY: "{"})


@pytest.mark.parametrize("bad", [float("inf"), float("-inf"), float("nan"), 1e300, -1.0])
def test_a_summary_with_an_impossible_number_is_not_counted_and_raises_nothing(bad):
    """A hostile trial_summary (inf, NaN, a step count no trial has) is ignored, not a crash at close."""
    for field in ("run", "trial", "steps", "plant_trial"):
        ledger = StepLedger()
        values = dict(zip(contract.SUMMARY_FIELDS, records.summary_array(0, 0, 3, -3.0, 1, 0, 0, 0)))
        values[field] = bad
        ledger.saw_summary(list(values.values()))
        if field == "steps" or not math.isfinite(bad):
            assert ledger.runs == [], (field, bad)
        for run in ledger.runs:
            ledger.run(run).describe()


def _counted(ledger: StepLedger) -> tuple:
    """Everything a ledger tells: per run and trial, recorded and implied per topic, and the unkeyed."""
    return tuple(ledger.run(r) for r in ledger.runs), ledger.unkeyed


def _same_length(values: list[float], count: int | None = None) -> bytes:
    """A ``state`` of the contract's length with these first values (and this element count)."""
    raw = bytearray(contract.encode_multiarray(np.array(values + [0.0] * (6 - len(values)))))
    if count is not None:
        raw[12:16] = count.to_bytes(4, "little")
    return bytes(raw)


@pytest.mark.parametrize("case", ["in_order", "a_key_goes_back", "a_malformed_message", "nan", "negative_step",
                                  "mixed_lengths", "one_message", "a_repeat", "count_1", "half_step", "inf",
                                  "huge_step", "bad_head"])
def test_a_batch_counts_exactly_what_its_messages_one_by_one_count(case, monkeypatch):
    """StepLedger.saw_steps (the recorder's batches of a poll) against saw_step for each message."""
    rng = np.random.default_rng(7)
    stream: list[tuple[str, bytes]] = []
    for k in range(4):  # four trials; a reseeded plant replays trial 0 in the middle for a_key_goes_back
        kk = 0 if case == "a_key_goes_back" and k == 2 else k
        for t in range(int(rng.integers(3, 90)) + 1):
            stream.append(("state", _state(kk, t)))
            if t:
                stream.append(("reward", _reward(kk, t)))
            stream.append(("action", _action(kk, t)))
    bad = {"a_malformed_message": b"\x00\x01\x00\x00" + bytes(60),
           "nan": contract.encode_multiarray(np.array([1.0, np.nan, 0, 1, 0.5, 0.0])),
           "negative_step": contract.encode_multiarray(np.array([1.0, -3.0, 0, 1, 0.5, 0.0])),
           "mixed_lengths": contract.encode_multiarray(np.array([1.0, 2.0, 0, 1, 0.5, 0.0, 7.0])),
           "a_repeat": _state(1, 2), "count_1": _same_length([1.0, 2.0], count=1),
           "half_step": _same_length([1.0, 2.5]), "inf": _same_length([np.inf, 2.0]),
           "huge_step": _same_length([1.0, 2e7]),
           "bad_head": b"\x01" + _state(1, 2)[1:]}.get(case)
    if bad is not None:
        stream.insert(len(stream) // 2, ("state", bad))
    one, batched = StepLedger(), StepLedger()
    for topic, raw in stream:
        one.saw_step(topic, raw)
    size = 1 if case == "one_message" else 37  # batches that straddle trials
    if case == "in_order":  # the arrays count, not the loop
        monkeypatch.setattr(batched, "saw_step", lambda *a: pytest.fail("saw_step called"))
    for topic in contract.STEP_TOPICS:
        mine = [raw for t, raw in stream if t == topic]
        for i in range(0, len(mine), size):
            batched.saw_steps(topic, mine[i:i + size])
    # The per-topic order is what counts (the ledger keeps each topic apart), so the interleaving differs.
    for ledger in (one, batched):
        for k in range(4):
            ledger.saw_summary(records.summary_array(0, k, 90, -90.0, 1, 0, k, 0))
    assert _counted(batched) == _counted(one)
    ones = [{t: {k: bytes(b).rstrip(b"\0") for k, b in by.items()} for t, by in led._seen.items()}  # noqa: SLF001
            for led in (one, batched)]
    assert ones[1] == ones[0] and ones[0]["state"]
    assert batched._last == one._last and batched._epoch == one._epoch  # noqa: SLF001 - the state carried over
    if case == "a_key_goes_back":
        assert one._epoch["state"] == 1  # noqa: SLF001 - the case does what it says
    if case in ("a_malformed_message", "nan", "negative_step", "count_1", "half_step", "inf", "huge_step"):
        assert one.unkeyed == 1
