"""Per-step completeness of a recording: the per-step messages held against the ones the trials imply.

A trial summary says how many steps its trial took and (``plant_trial``) which ``trial`` index
its ``state``/``reward``/``action`` messages carry; so a recording knows, per trial, which
per-step messages it should hold: ``steps + 1`` states, ``steps`` rewards, ``steps`` actions
(:func:`sutton_rl.contract.implied_steps`).  :class:`StepLedger` counts them, each
``(trial, step)`` key once per topic (a resent action or a republished reply is not counted
twice, and a message no summary implies, such as a real-time plant's steps after the learner
ended its trial, is not counted at all).  The recorder node keeps one while it records and
writes its counts into each run's ``sutton_rl.run`` metadata at close
(:data:`sutton_rl.contract.STEP_COUNTS_KEY`); the reader keeps one over the messages of a
file, so ``sutton-rl analyze`` reports completeness for a file whose recorder was killed too.

**Which trial a per-step message belongs to.**  Per-step messages carry the plant's trial
index only, and a plant reseeded between runs (graph mode) or restarted counts from 0 again.
So each topic is read as a sequence of *epochs*: a message whose ``(trial, step)`` is lower
than the last one of its topic (a topic's messages come from one publisher, in order) starts
the next epoch, and so does a summary whose ``plant_trial`` is not above the last one.  The
``n``-th epoch of every topic is the ``n``-th of the summaries.  (A topic that lost every
message of a whole epoch would shift the later ones: that is not a loss a recorder that
records at all can have, and one that did shows as nothing recorded for those trials.)

Standard library and numpy only (layer 2, below the ROS layer that feeds it).
"""

from __future__ import annotations

import json
import math
import struct
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from sutton_rl import contract

#: Steps above this are not keyed (a malformed message must not allocate gigabytes).
MAX_STEP = 10_000_000

_CDR_HEAD = b"\x00\x01\x00\x00\x00\x00\x00\x00"  # plain CDR, little endian, no layout dims
_CDR_ROW = np.frombuffer(_CDR_HEAD, dtype=np.uint8)
# From byte 12: the element count, 4 bytes of padding, then the first two elements.
_HEAD = {"f8": struct.Struct("<I4xdd"), "i8": struct.Struct("<I4xqq")}
_KIND = {contract.STATE: "f8", contract.REWARD: "f8", contract.ACTION: "i8"}


def step_key(topic: str, raw: bytes | memoryview) -> tuple[int, int] | None:
    """``(trial, step)`` of a serialized per-step message of ``topic``, or None if it has none.

    The contract's per-step messages have an empty layout, so the two numbers sit at byte 20
    (about a microsecond: the recorder calls this for every message it records).
    """
    kind = _KIND[topic]
    if len(raw) >= 36 and raw[:8] == _CDR_HEAD:
        n, a, b = _HEAD[kind].unpack_from(raw, 12)
        if n < 2:
            return None
    else:
        try:
            data = contract.multiarray_data(bytes(raw), kind)
        except ValueError:
            return None
        if len(data) < 2:
            return None
        a, b = data[0], data[1]
    if not (0 <= a <= 2**53 and 0 <= b <= MAX_STEP):  # also False for NaN
        return None
    ia, ib = int(a), int(b)
    if ia != a or ib != b:
        return None
    return ia, ib


@dataclass(frozen=True)
class TrialSteps:
    """One trial's per-step messages: recorded and implied, per topic (:data:`contract.STEP_COUNT_COLUMNS`)."""

    trial: int
    plant_trial: int
    state: int
    state_implied: int
    reward: int
    reward_implied: int
    action: int
    action_implied: int

    @property
    def recorded(self) -> int:
        return self.state + self.reward + self.action

    @property
    def implied(self) -> int:
        return self.state_implied + self.reward_implied + self.action_implied

    @property
    def missing(self) -> int:
        return self.implied - self.recorded

    def row(self) -> list[int]:
        return [getattr(self, c) for c in contract.STEP_COUNT_COLUMNS]


@dataclass(frozen=True)
class RunSteps:
    """A run's per-step completeness: one :class:`TrialSteps` per trial summary, in trial order."""

    run: int
    trials: tuple[TrialSteps, ...]

    @property
    def recorded(self) -> int:
        return sum(t.recorded for t in self.trials)

    @property
    def implied(self) -> int:
        return sum(t.implied for t in self.trials)

    @property
    def missing(self) -> int:
        return self.implied - self.recorded

    def by_topic(self) -> dict[str, tuple[int, int]]:
        """``{topic: (recorded, implied)}`` over the run."""
        return {t: (sum(getattr(r, t) for r in self.trials), sum(getattr(r, f"{t}_implied") for r in self.trials))
                for t in contract.STEP_TOPICS}

    def keys(self) -> dict[str, str]:
        """The ``sutton_rl.run`` metadata keys (:data:`contract.STEP_COUNTS_KEY` and the totals)."""
        table = {"columns": list(contract.STEP_COUNT_COLUMNS), "rows": [t.row() for t in self.trials]}
        return {contract.STEP_COUNTS_KEY: json.dumps(table, separators=(",", ":")),
                contract.STEP_RECORDED_KEY: str(self.recorded), contract.STEP_IMPLIED_KEY: str(self.implied)}

    def describe(self, limit: int = 8) -> str:
        """One line: ``run 0: 23257 of 23257 per-step messages (state 7792/7792, ...)``, and the lossy trials."""
        topics = ", ".join(f"{t} {r}/{i}" for t, (r, i) in self.by_topic().items())
        text = f"run {self.run}: {self.recorded} of {self.implied} per-step messages recorded ({topics})"
        lossy = [t for t in self.trials if t.missing]
        if not lossy:
            return text + ", none missing"
        shown = "; ".join(f"trial {t.trial}: {t.missing} missing ({t.state}/{t.state_implied} states)"
                          for t in lossy[:limit])
        more = f"; … {len(lossy) - limit} more trials" if len(lossy) > limit else ""
        return f"{text}, {self.missing} MISSING in {len(lossy)} trials ({shown}{more})"


def run_steps_from_keys(run: int, meta: Mapping[str, str]) -> RunSteps | None:
    """The :class:`RunSteps` a ``sutton_rl.run`` record holds (None without :data:`contract.STEP_COUNTS_KEY`).

    ``ValueError`` (one line) when the key is there but is not the table it should be.
    """
    raw = meta.get(contract.STEP_COUNTS_KEY)
    if raw is None:
        return None
    try:
        table = json.loads(raw) if isinstance(raw, str) else raw
        cols = table["columns"]
        rows = table["rows"]
    except (ValueError, TypeError, KeyError):
        raise ValueError(f"{contract.STEP_COUNTS_KEY} is not JSON {{columns, rows}}") from None
    if list(cols) != list(contract.STEP_COUNT_COLUMNS):
        raise ValueError(f"{contract.STEP_COUNTS_KEY} has columns {cols}, expected {list(contract.STEP_COUNT_COLUMNS)}")
    try:
        trials = tuple(TrialSteps(*(int(v) for v in row)) for row in rows)
    except (TypeError, ValueError):
        raise ValueError(f"{contract.STEP_COUNTS_KEY} has a row that is not {len(cols)} integers") from None
    return RunSteps(int(run), trials)


class StepLedger:
    """Counts per-step messages per trial against the trial summaries (see the module docstring)."""

    def __init__(self) -> None:
        self._seen: dict[str, dict[tuple[int, int], bytearray]] = {t: {} for t in contract.STEP_TOPICS}
        self._last: dict[str, tuple[int, int]] = {t: (-1, -1) for t in contract.STEP_TOPICS}
        self._epoch: dict[str, int] = dict.fromkeys(contract.STEP_TOPICS, 0)
        self._summaries: dict[int, dict[int, tuple[int, int, int]]] = {}  # run -> trial -> (epoch, plant_trial, steps)
        self._summary_last = -1
        self._summary_epoch = 0
        #: Per-step messages without a usable ``(trial, step)`` key (recorded, not counted).
        self.unkeyed = 0

    def saw_step(self, topic: str, raw: bytes | memoryview) -> None:
        """A serialized ``state``/``reward``/``action`` message was recorded."""
        # The recorder's per-message path: the contract's layout decoded in place (step_key's
        # fast path, inlined: a call less per message); anything else through step_key.
        if len(raw) >= 36 and raw[:8] == _CDR_HEAD:
            n, a, b = _HEAD[_KIND[topic]].unpack_from(raw, 12)
            if n >= 2 and 0 <= a <= 2**53 and 0 <= b <= MAX_STEP:
                trial, step = int(a), int(b)
                if trial == a and step == b:
                    self.saw_key(topic, trial, step)
                    return
        key = step_key(topic, raw)
        if key is None:
            self.unkeyed += 1
            return
        self.saw_key(topic, *key)

    def saw_steps(self, topic: str, datas: list[bytes]) -> None:
        """:meth:`saw_step` for each of ``datas`` (messages of ``topic`` in the order recorded): the same counts.

        The recorder's batches: messages of the contract's layout whose keys never go back
        are counted as arrays (:meth:`_batch_keys`); any other batch message by message.
        """
        keys = self._batch_keys(topic, datas)
        if keys is None:
            for raw in datas:
                self.saw_step(topic, raw)
            return
        trial, step = keys
        self._last[topic] = (int(trial[-1]), int(step[-1]))
        seen, epoch = self._seen[topic], self._epoch[topic]
        for t in np.unique(trial).tolist():
            steps = step[trial == t]
            top = int(steps.max())
            bits = seen.get((epoch, t))
            if bits is None:
                bits = seen[(epoch, t)] = bytearray(max(64, top + 1))
            elif top >= len(bits):
                bits.extend(bytes(max(top + 1 - len(bits), len(bits))))
            view = np.frombuffer(bits, dtype=np.uint8)
            view[steps] = 1
            del view  # the bytearray must not stay exported: a later step extends it

    def _batch_keys(self, topic: str, datas: list[bytes]) -> tuple[np.ndarray, np.ndarray] | None:
        """The ``(trial, step)`` keys of a batch as int64 arrays, if :meth:`saw_step` would key every
        message by its fast path and none goes back (no new epoch); otherwise None."""
        n = len(datas)
        size = len(datas[0]) if n else 0
        if n < 2 or size < 36 or any(len(d) != size for d in datas):
            return None
        rows = np.frombuffer(b"".join(datas), dtype=np.uint8).reshape(n, size)
        kind = _KIND[topic]
        trial = rows[:, 20:28].copy().view("<" + kind).ravel()  # the layout of _HEAD
        step = rows[:, 28:36].copy().view("<" + kind).ravel()
        count = rows[:, 12:16].copy().view("<u4").ravel()
        if not ((rows[:, :8] == _CDR_ROW).all() and (count >= 2).all() and (trial >= 0).all()
                and (trial <= 2**53).all() and (step >= 0).all() and (step <= MAX_STEP).all()):
            return None
        if kind == "f8" and not ((trial == np.floor(trial)).all() and (step == np.floor(step)).all()):
            return None
        trial, step = trial.astype(np.int64), step.astype(np.int64)
        last_trial, last_step = self._last[topic]
        prev_t = np.concatenate(([last_trial], trial[:-1]))
        prev_s = np.concatenate(([last_step], step[:-1]))
        if ((trial < prev_t) | ((trial == prev_t) & (step < prev_s))).any():
            return None
        return trial, step

    def saw_key(self, topic: str, trial: int, step: int) -> None:
        """A per-step message of ``topic`` with ``(trial, step)`` was recorded."""
        key = (trial, step)
        if key < self._last[topic]:
            self._epoch[topic] += 1
        self._last[topic] = key
        seen = self._seen[topic]
        k = (self._epoch[topic], trial)
        bits = seen.get(k)
        if bits is None:
            bits = seen[k] = bytearray(max(64, step + 1))
        elif step >= len(bits):
            bits.extend(bytes(max(step + 1 - len(bits), len(bits))))
        bits[step] = 1

    def saw_summary(self, data: object) -> None:
        """A ``trial_summary``'s data (:data:`contract.SUMMARY_FIELDS`) was recorded; others are ignored."""
        try:
            vals = [float(v) for v in data]  # type: ignore[union-attr]
        except (TypeError, ValueError):
            return
        if len(vals) != len(contract.SUMMARY_FIELDS) or not all(math.isfinite(v) for v in vals):
            return  # NaN or inf: no count to take from it (int(inf) would raise)
        f = dict(zip(contract.SUMMARY_FIELDS, vals))
        if not 0 <= f["steps"] <= MAX_STEP:
            return  # nor from a step count no trial has (len(range(1e300)) would raise)
        run, trial, steps, plant_trial = int(f["run"]), int(f["trial"]), int(f["steps"]), int(f["plant_trial"])
        by_trial = self._summaries.setdefault(run, {})
        if trial in by_trial:
            return  # a repeated summary (the reader keeps the first one too)
        if plant_trial != contract.NO_PLANT_TRIAL:
            if plant_trial <= self._summary_last:
                self._summary_epoch += 1
            self._summary_last = plant_trial
        by_trial[trial] = (self._summary_epoch, plant_trial, steps)

    @property
    def runs(self) -> list[int]:
        """Runs with at least one summary, in order."""
        return sorted(self._summaries)

    def _count(self, topic: str, epoch: int, plant_trial: int, steps: int) -> tuple[int, int]:
        implied = contract.implied_steps(topic, steps)
        if plant_trial == contract.NO_PLANT_TRIAL:
            return 0, 0
        bits = self._seen[topic].get((epoch, plant_trial))
        if bits is None:
            return 0, len(implied)
        return sum(bits[implied.start:min(implied.stop, len(bits))]), len(implied)

    def run(self, run: int) -> RunSteps:
        """The per-trial counts of ``run`` (trials without a summary are not counted)."""
        out = []
        for trial, (epoch, pt, steps) in sorted(self._summaries.get(int(run), {}).items()):
            counts = [c for topic in contract.STEP_TOPICS for c in self._count(topic, epoch, pt, steps)]
            out.append(TrialSteps(trial, pt, *counts))
        return RunSteps(int(run), tuple(out))
