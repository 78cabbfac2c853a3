"""Plant conformance: what a plant was seen to do, judged rule by rule (no ROS here).

``sutton-rl check-plant`` (:mod:`sutton_rl.ros.check_plant`) drives a plant for a few
trials and records everything into :class:`~sutton_rl.plant_observations.Observations`
(re-exported here): the graph's endpoints, every ``reset`` call, every ``state``/``reward``
message with its arrival time, every action sent and why, and the probe windows in which
it sent actions the plant must ignore.
:func:`judge` turns that record into one :class:`Verdict` per rule of
:data:`sutton_rl.contract.PLANT_RULES`, with the evidence; :data:`CHECKS` holds one check
per rule id (a test holds the two together, so a rule added to the contract without a
check fails it).

Messages are grouped by **segment**: segment ``i`` begins when the checker makes its
``i``-th ``reset`` call, so a plant that repeats trial indices (the fault the ``reset``
rule finds) does not mix its trials up.
"""

from __future__ import annotations

import math
import statistics
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from sutton_rl import contract
from sutton_rl.contract import (
    FAIL,
    INFO,
    NO_ACTION,
    REWARD_LEN,
    STATE_HEADER,
    STATUS_NAMES,
    STATUS_RUNNING,
    WARN,
    Rule,
)
from sutton_rl.plant_observations import (  # noqa: F401 - re-exported: the checker records into these
    CONFIRM,
    DRIVE,
    LOCKSTEP,
    PROBE,
    REALTIME,
    Endpoint,
    Msg,
    Observations,
    Probe,
    ResetCall,
    Sent,
    show,
)

PASS_, WARN_, FAIL_, INFO_, SKIP_ = "PASS", "WARN", "FAIL", "INFO", "SKIP"
#: What breaking a rule of each level makes of its verdict.
BROKEN = {FAIL: FAIL_, WARN: WARN_, INFO: INFO_}
#: Examples of a fault shown in a verdict's evidence (the count says how many there were).
EXAMPLES = 3


@dataclass(frozen=True)
class Verdict:
    """The outcome of one rule: PASS / WARN / FAIL / INFO / SKIP and the evidence."""

    rule: Rule
    status: str
    evidence: str

    def line(self, width: int = 14) -> str:
        """``PASS  reset           trial=0, 1, 2 from 3 calls``."""
        return f"{self.status:<4}  {self.rule.id:<{width}}  {self.evidence}"


def _faults(items: list[str], what: str = "") -> str:
    """The first :data:`EXAMPLES` faults, and how many there were."""
    head = "; ".join(items[:EXAMPLES])
    more = f" (and {len(items) - EXAMPLES} more{what})" if len(items) > EXAMPLES else ""
    return head + more


def _verdict(rule_id: str, faults: list[str], ok: str) -> Verdict:
    rule = contract.RULES[rule_id]
    if faults:
        return Verdict(rule, BROKEN[rule.level], _faults(faults))
    return Verdict(rule, PASS_, ok)


def _skip(rule_id: str, why: str) -> Verdict:
    return Verdict(contract.RULES[rule_id], SKIP_, f"not checked: {why}")


def _segments(obs: Observations) -> dict[int, ResetCall]:
    return {c.seg: c for c in obs.resets}


def _answer_trial(call: ResetCall) -> int | None:
    if not call.success or call.message is None:
        return None
    try:
        return contract.parse_reset_answer(call.message)
    except ValueError:
        return None


@dataclass(frozen=True)
class Lost:
    """The plant left the graph or stopped answering after a probe: that probe's rule fails."""

    rule: str  # the rule of the probe
    probe: Sent  # the last probe sent before the plant was seen gone (or, still listed, the last one)
    left: bool  # seen gone from the graph (else still listed, but silent)
    text: str  # the evidence


def lost_after_probe(obs: Observations) -> Lost | None:
    """The probe after which the plant went silent, when the check ended that way.

    The suspects are the probes sent after the plant's last message, and those of the probe
    window it was last heard in (a real-time plant steps while the probes go out).  Of them
    the last one sent before the plant was seen gone from the graph is named (the checker
    sends lock-step probes a ``window`` apart, watching the graph); a plant still listed
    is named with all of them.  No probe among them: the silence is not a probe's matter.
    """
    if obs.gave_up is None:
        return None
    heard = [m.t for m in obs.states + obs.rewards] + [c.answered for c in obs.resets if c.answered is not None]
    last = max(heard, default=-math.inf)
    window = next((p for p in reversed(obs.probes) if p.t0 <= last <= p.t2), None)
    since = window.t0 if window is not None else last
    left = obs.left is not None and obs.left <= obs.gave_up
    until = obs.left if left else obs.gave_up
    probes = [s for s in obs.sent if s.purpose.startswith(PROBE) and since <= s.t <= until]
    if not probes:
        return None
    p = probes[-1]
    rule = p.purpose[len(PROBE):]
    shown = ", ".join(show(s.data) for s in probes)
    if left:
        text = (f"the plant left the graph after the {rule} probe {show(p.data)} (seen gone {obs.left - p.t:.2g} s "
                f"after it was sent; the probes since its last message: {shown})")
    else:
        text = (f"the plant stopped answering after the {rule} probes {shown}: {obs.gave_up_on} (it is still on the "
                "graph)")
    return Lost(rule, p, left, text)


def _lost_faults(obs: Observations, rule: str) -> list[str]:
    lost = lost_after_probe(obs)
    return [lost.text] if lost is not None and lost.rule == rule else []


def _not_reached(obs: Observations, default: str) -> str:
    """Why a probe was not made: the checker's reason, the plant lost after an earlier probe, or ``default``."""
    lost = lost_after_probe(obs)
    return obs.skipped or (lost.text if lost is not None else default)


# ============================================================================= the checks


def check_types(obs: Observations) -> Verdict:
    """Publishers of ``state``/``reward``, the subscription of ``action`` and the ``reset`` server, by type."""
    faults = []
    want = contract.TOPICS
    for name, eps, role in ((contract.STATE, obs.state_pubs, "publisher"),
                            (contract.REWARD, obs.reward_pubs, "publisher"),
                            (contract.ACTION, obs.action_subs, "subscription")):
        if not eps:
            faults.append(f"no {role} of {_name(obs, name)}")
        faults += [f"{e.node} has {_name(obs, name)} as {e.type}, not {want[name].type}"
                   for e in eps if e.type != want[name].type]
    faults += [f"{e.node} serves {_name(obs, contract.RESET)} as {e.type}, not {contract.TRIGGER}"
               for e in obs.reset_servers if e.type != contract.TRIGGER]
    nodes = sorted({e.node for e in obs.state_pubs + obs.reward_pubs + obs.action_subs + obs.reset_servers})
    return _verdict("types", faults,
                    f"state, reward, action and reset as the contract says (plant: {', '.join(nodes)})")


def check_qos(obs: Observations) -> Verdict:
    """Each endpoint's QoS against the learner's side (``rclpy.qos.qos_check_compatible`` in the node)."""
    eps = [(contract.STATE, e) for e in obs.state_pubs] + [(contract.REWARD, e) for e in obs.reward_pubs] + \
          [(contract.ACTION, e) for e in obs.action_subs]
    if not eps:
        return _skip("qos", "no state/reward publisher or action subscription on the graph")
    errors = [f"{_name(obs, n)} of {e.node} offers {e.qos}: incompatible with the learner's "
              f"{contract.STEP_QOS.describe()} ({e.reason})" for n, e in eps if e.compatible == "error"]
    if errors:
        return Verdict(contract.RULES["qos"], FAIL_, _faults(errors))
    warnings = [f"{_name(obs, n)} of {e.node} ({e.qos}): {e.reason}" for n, e in eps if e.compatible == "warning"]
    if warnings:
        return Verdict(contract.RULES["qos"], WARN_, "compatibility not certain: " + _faults(warnings))
    shown = "; ".join(f"{n}: {e.qos}" for n, e in eps)
    return Verdict(contract.RULES["qos"], PASS_, f"compatible with the learner's ({shown})")


def check_reset(obs: Observations) -> Verdict:
    """The service is there; each answer is success and ``trial=<k>``; k counts up by one."""
    if not obs.reset_servers:
        return Verdict(contract.RULES["reset"], FAIL_, f"no {_name(obs, contract.RESET)} service on the graph")
    if not obs.resets:
        return _skip("reset", obs.skipped or "no reset call was made")
    faults, ks = [], []
    for i, c in enumerate(obs.resets, 1):
        if c.success is None:  # the reset_latency rule's fault, not this one's
            ks.append(None)
            continue
        if not c.success:
            faults.append(f"call {i} answered success=false ({c.message!r})")
            ks.append(None)
            continue
        try:
            ks.append(contract.parse_reset_answer(c.message or ""))
        except ValueError as exc:
            faults.append(str(exc))
            ks.append(None)
    for i in range(1, len(ks)):
        if ks[i] is not None and ks[i - 1] is not None and ks[i] != ks[i - 1] + 1:
            faults.append(f"answers trial={ks[i - 1]} then trial={ks[i]}: k must count up by one per call")
    answered = [k for k in ks if k is not None]
    if not answered and not faults:
        return _skip("reset", "no reset call was answered (see reset_latency)")
    retried = " (the first call was made again: its answer did not come)" if any(c.retried for c in obs.resets) else ""
    return _verdict("reset", faults, f"trial={', '.join(map(str, answered))} from {len(ks)} calls{retried}")


def _start_of(obs: Observations, seg: int) -> Msg | None:
    return next((m for m in obs.states if m.seg == seg and m.key() is not None and m.key()[1] == 0), None)


def check_reset_latency(obs: Observations) -> Verdict:
    """Each reset answered, and its start state in, within ``timeout``; WARN above the contract's fraction of it."""
    if not obs.resets:
        return _skip("reset_latency", obs.skipped or "no reset call was made")
    lost = lost_after_probe(obs)
    warn_at = contract.RESET_LATENCY_WARN_FRACTION * obs.timeout
    faults, warnings, worst = [], [], 0.0
    for i, c in enumerate(obs.resets, 1):
        if c.success is None:
            if lost is None:
                faults.append(f"call {i} was not answered within {obs.timeout:g} s (a learner with plant_timeout "
                              f"{obs.timeout:g} s aborts the trial)")
            continue
        if c.answered is None:  # answered, when not recorded
            continue
        start = _start_of(obs, c.seg)
        took = max(c.answered, start.t if start is not None else -math.inf) - c.t
        worst = max(worst, took)
        what = "answered" if start is None or c.answered >= start.t else "its start state came"
        if took > obs.timeout:
            faults.append(f"call {i}: {what} after {took:.2f} s, later than the timeout {obs.timeout:g} s (a learner "
                          "with that plant_timeout aborts the trial)")
        elif took > warn_at:
            warnings.append(f"call {i}: {what} after {took:.2f} s, later than {contract.RESET_LATENCY_WARN_FRACTION:g}"
                            f" of the timeout {obs.timeout:g} s (a learner with that plant_timeout is close to "
                            "aborting the trial)")
    rule = contract.RULES["reset_latency"]
    if not faults and all(c.answered is None for c in obs.resets):
        return _skip("reset_latency", "no answer's time was recorded")
    if faults:
        return Verdict(rule, FAIL_, _faults(faults + warnings))
    if warnings:
        return Verdict(rule, WARN_, _faults(warnings))
    note = f" ({lost.text})" if lost is not None and any(c.success is None for c in obs.resets) else ""
    return Verdict(rule, PASS_, f"answered with its start state in at most {worst:.3g} s (warning above "
                                f"{warn_at:.3g} s, timeout {obs.timeout:g} s){note}")


def check_reply_order(obs: Observations) -> Verdict:
    """Per step: the reward's source timestamp is not after the state's (arrival order is no evidence)."""
    if obs.states and check_one_reply(obs).status != PASS_:  # keys that do not pair say nothing of the order
        return _skip("reply_order", "states and rewards do not pair one to one by key (see one_reply)")
    pairs = []
    for seg in sorted({m.seg for m in obs.states}):
        rewards: dict[tuple[int, int], Msg] = {}
        for m in _first_copies(obs, obs.rewards, seg):
            rewards.setdefault(m.key(), m)
        states: dict[tuple[int, int], Msg] = {}
        for m in _first_copies(obs, obs.states, seg):
            states.setdefault(m.key(), m)
        pairs += [(states[k], rewards[k]) for k in states if k in rewards and k[1] >= 1]  # a start has no reward
    timed = [(s, r) for s, r in pairs if s.src is not None and r.src is not None]
    if not timed:
        why = "no step had both messages" if not pairs else "the middleware gave no source timestamps"
        return _skip("reply_order", obs.skipped or why)
    early = [(s, r) for s, r in timed if s.src < r.src]
    faults = [f"state {s.show()} was written {(r.src - s.src) / 1e6:.3g} ms before its reward {r.show()}"
              for s, r in early]
    what = f" ({len(early)} of {len(timed)} steps; by the writers' source timestamps)" if early else ""
    v = _verdict("reply_order", faults, f"{len(timed)} steps: each reward written before its state (by the writers' "
                                        "source timestamps)")
    return Verdict(v.rule, v.status, v.evidence + what) if early else v


def check_start_state(obs: Observations) -> Verdict:
    """One state ``[k, 0, 0, -1, x…]`` per answered reset, k the answer's."""
    calls = [c for c in obs.resets if c.success]
    if not calls:
        return _skip("start_state", obs.skipped or "no reset call was answered")
    faults = []
    for c in calls:
        k = _answer_trial(c)
        starts = [m for m in obs.states if m.seg == c.seg and m.key() is not None and m.key()[1] == 0]
        if not starts:
            faults.append(f"no state of step 0 after reset answered {c.message!r}")
            continue
        if len(starts) > 1:
            faults.append(f"{len(starts)} states of step 0 after one reset ({', '.join(m.show() for m in starts[:2])})")
        m = starts[0]
        head = m.data[:STATE_HEADER]
        want = (k, 0, STATUS_RUNNING, NO_ACTION)
        if len(head) < STATE_HEADER or k is None or tuple(head) != want:
            faults.append(f"start state {m.show()} after reset answered {c.message!r}: expected "
                          f"[{k}, 0, {STATUS_RUNNING}, {NO_ACTION}, x…]")
    return _verdict("start_state", faults, f"{len(calls)} start states [k, 0, 0, -1, x…], k as answered")


def check_one_reply(obs: Observations) -> Verdict:
    """Per segment: state and reward keys pair one to one, each once, steps consecutive."""
    if not obs.states:
        return _skip("one_reply", obs.skipped or "no state arrived")
    faults = []
    segs = sorted({m.seg for m in obs.states} | {m.seg for m in obs.rewards})
    steps_seen = 0
    for seg in segs:
        # An unchanged copy in a probe window answers a probe that repeats the step's key: the
        # plant re-published the step (a duplicate action's answer), it did not step twice.
        s_keys = Counter(m.key() for m in _first_copies(obs, obs.states, seg) if m.key()[1] >= 1)
        r_keys = Counter(m.key() for m in _first_copies(obs, obs.rewards, seg))
        steps_seen += len(s_keys)
        faults += [f"state [{k}, {t}] came {n} times" for (k, t), n in sorted(s_keys.items()) if n > 1]
        faults += [f"reward [{k}, {t}] came {n} times" for (k, t), n in sorted(r_keys.items()) if n > 1]
        faults += [f"state [{k}, {t}, …] has no reward [{k}, {t}, r]" for (k, t) in sorted(set(s_keys) - set(r_keys))]
        faults += [f"reward [{k}, {t}, r] has no state [{k}, {t}, …]" for (k, t) in sorted(set(r_keys) - set(s_keys))]
        by_trial: dict[int, list[int]] = {}
        for k, t in s_keys:
            by_trial.setdefault(k, []).append(t)
        for k, ts in by_trial.items():
            ts.sort()
            for a, b in zip([0, *ts], ts):
                if b != a + 1:
                    faults.append(f"trial {k}: states of step {a} then {b} (a step skipped)")
    return _verdict("one_reply", faults, f"{steps_seen} steps, each one reward and one state with the same key")


def _first_copies(obs: Observations, msgs: list[Msg], seg: int) -> list[Msg]:
    """The keyed messages of segment ``seg``, without unchanged copies that came in a probe window."""
    out, seen = [], set()
    for m in msgs:
        if m.seg != seg or m.key() is None:
            continue
        if m.data in seen and obs.in_probe(m) is not None:
            continue
        seen.add(m.data)
        out.append(m)
    return out


def check_reward(obs: Observations) -> Verdict:
    """Each reward is 3 finite numbers."""
    if not obs.rewards:
        return _skip("reward", obs.skipped or "no reward arrived")
    faults = []
    for m in obs.rewards:
        if len(m.data) != REWARD_LEN:
            faults.append(f"reward {m.show()} has {len(m.data)} numbers, not {REWARD_LEN}")
        elif not all(math.isfinite(v) for v in m.data):
            faults.append(f"reward {m.show()} is not finite")
    rs = [m.data[2] for m in obs.rewards if len(m.data) == REWARD_LEN and math.isfinite(m.data[2])]
    span = f"r in [{min(rs):.6g}, {max(rs):.6g}]" if rs else ""
    return _verdict("reward", faults, f"{len(obs.rewards)} rewards [trial, step, r], {span}")


def check_observation(obs: Observations) -> Verdict:
    """The same observation length in every state (>= 1), every number finite."""
    if not obs.states:
        return _skip("observation", obs.skipped or "no state arrived")
    n0 = len(obs.states[0].data) - STATE_HEADER
    faults = []
    if n0 < 1:
        faults.append(f"state {obs.states[0].show()} has no observation (needs [trial, step, status, applied, x…])")
    for m in obs.states:
        n = len(m.data) - STATE_HEADER
        if n != n0:
            faults.append(f"state {m.show()} has an observation of {n} numbers; the first had {n0}")
        elif not all(math.isfinite(v) for v in m.data):
            faults.append(f"state {m.show()} holds NaN or infinity")
    return _verdict("observation", faults, f"{len(obs.states)} states, x of {n0} numbers, all finite")


def check_status(obs: Observations) -> Verdict:
    """Codes 0/1/2 only; after 1 or 2 no further step of that trial."""
    if not obs.states:
        return _skip("status", obs.skipped or "no state arrived")
    faults, ends = _lost_faults(obs, "status"), 0
    codes = Counter()
    for m in obs.states:
        if len(m.data) <= 2:
            continue
        s = m.data[2]
        codes[s] += 1
        if not (math.isfinite(s) and s == int(s) and int(s) in STATUS_NAMES):
            faults.append(f"state {m.show()} has status {show([s])[1:-1]}; allowed "
                          + ", ".join(f"{c} {n}" for c, n in STATUS_NAMES.items()))
    for end in obs.states:
        k = end.key()
        if k is None or len(end.data) <= 2 or end.data[2] == STATUS_RUNNING or k[1] == 0:
            continue
        ends += 1
        later = [m for m in obs.states if m.seg == end.seg and m.key() is not None and m.key()[0] == k[0]
                 and m.key()[1] > k[1]]
        if later:
            faults.append(f"stepped on after {end.show()}: {', '.join(m.show() for m in later[:2])}")
    after = [p for p in obs.probes if p.rule == "status"]
    seen = ", ".join(f"{int(c) if math.isfinite(c) and c == int(c) else c} ×{n}" for c, n in sorted(codes.items()))
    if not ends:
        return _verdict("status", faults, f"codes seen: {seen}; no trial ended, so 'no step after the end' was not "
                                          "seen (a plant-side max_steps would end one)")
    note = " and ignored an action after it" if after else ""
    return _verdict("status", faults, f"codes seen: {seen}; {ends} trials ended, no step after the end{note}")


def check_applied_action(obs: Observations) -> Verdict:
    """A valid index; in lock-step the action sent for that step (probe windows aside)."""
    if obs.mode is None:
        return _skip("applied_action", obs.skipped or "the plant took no step")
    faults, n = [], 0
    for m in obs.states:
        k = m.key()
        if k is None or k[1] < 1 or len(m.data) < STATE_HEADER or obs.in_probe(m) is not None:
            continue
        a = m.data[3]
        n += 1
        if not obs.valid_action(a):
            faults.append(f"state {m.show()} says it applied {show([a])[1:-1]}, not an action index"
                          + (f" in range({obs.n_actions})" if obs.n_actions else ""))
            continue
        if obs.mode == LOCKSTEP:
            sent = obs.driven(m.seg, k[0], k[1] - 1, m.t)
            if sent is not None and sent.data[2] != a:
                faults.append(f"state {m.show()} says it applied {int(a)}; the action sent was {show(sent.data)}")
    how = "the action sent for each step" if obs.mode == LOCKSTEP else "a valid index at each step"
    return _verdict("applied_action", faults, f"{n} steps: {how}")


def _probe_faults(obs: Observations, rule: str) -> tuple[list[str], int]:
    faults = _lost_faults(obs, rule)
    windows = [p for p in obs.probes if p.rule == rule]
    # What a state says it applied tells which action moved the plant only when the plant
    # reports it right elsewhere (else the applied_action rule fails, and only it).
    trust = windows and check_applied_action(obs).status == PASS_
    for p in windows:
        # Steps past the probed one: a plant that answers a duplicate of the action that led to
        # its step by re-publishing that step (issue 10's rule) has not stepped.
        inside = [m for m in obs.states if p.holds(m) and m.key() is not None and m.key()[0] == p.trial
                  and m.key()[1] > p.step]
        sent = ", ".join(show(d) for d in p.probes)
        if obs.mode == LOCKSTEP:
            early = [m for m in inside if m.t < p.t1]
            wrong = [m for m in inside if trust and len(m.data) > 3 and m.data[3] != p.confirm]
            extra = [m for m in inside if m.key()[1] > p.step + 1]
            if early or wrong or extra:
                seen = early or wrong or extra
                faults.append(f"after {sent} at step {p.step} the plant stepped: "
                              f"{', '.join(m.show() for m in seen[:2])}"
                              + (f" (before the valid action [{p.trial}, {p.step}, {p.confirm}] was sent)"
                                 if early else ""))
        else:
            bad = [m for m in inside if trust and len(m.data) > 3
                   and (m.data[3] == p.value or not obs.valid_action(m.data[3]))]
            if bad:
                faults.append(f"after {sent} the plant applied {show([bad[0].data[3]])[1:-1]}: {bad[0].show()}")
    return faults, len(windows)


def check_stale_action(obs: Observations) -> Verdict:
    """Actions of another trial (or, lock-step, another step) do not move the plant."""
    faults, n = _probe_faults(obs, "stale_action")
    if not n:
        return _skip("stale_action", _not_reached(obs, "no trial ran long enough to probe (2 steps)"))
    probes = next(p for p in obs.probes if p.rule == "stale_action").probes
    what = "" if obs.mode == LOCKSTEP else " (real-time: an old step's action is the latest command, not probed)"
    return _verdict("stale_action", faults, f"ignored {', '.join(show(d) for d in probes)}{what}")


def check_bad_action(obs: Observations) -> Verdict:
    """Malformed actions and out-of-range indices do not move the plant."""
    faults, n = _probe_faults(obs, "bad_action")
    if not n:
        return _skip("bad_action", _not_reached(obs, "no trial ran long enough to probe (2 steps)"))
    probes = next(p for p in obs.probes if p.rule == "bad_action").probes
    return _verdict("bad_action", faults, f"ignored {', '.join(show(d) for d in probes)}")


def check_republish(obs: Observations) -> Verdict:
    """Lock-step: the duplicate of the action that led to step t got reward and state [k, t] again, unchanged."""
    if obs.mode == REALTIME:
        return Verdict(contract.RULES["republish"], PASS_, "not a lock-step plant: a real-time plant steps on its "
                                                            "own clock (a duplicate action is no new command)")
    windows = [p for p in obs.probes if p.rule == "republish"]
    if not windows:
        return _skip("republish", _not_reached(obs, "no trial ran long enough to probe (2 steps)"))
    lost = _lost_faults(obs, "republish")
    if lost:  # a plant lost to a probe fails, whatever the rule's level
        return Verdict(contract.RULES["republish"], FAIL_, lost[0])

    def same(a: Msg, b: Msg) -> bool:  # NaN-aware: a plant that sent NaN sends the same NaN again
        return tuple(map(repr, a.data)) == tuple(map(repr, b.data))

    faults, ok = [], []
    for p in windows:
        key = (p.trial, p.step)
        sent = show(p.probes[0])
        states = [m for m in obs.states if m.seg == p.seg and m.key() == key]
        before = [m for m in obs.rewards if m.seg == p.seg and m.t < p.t0]
        again_s = [m for m in states[1:] if p.holds(m)]
        # The step's reward is whatever the plant sent with it (its key is the one-reply rule's matter).
        again_r = [m for m in obs.rewards if p.holds(m) and m.t >= p.t0 and any(same(m, b) for b in before)]
        if not again_s or not again_r:
            missing = " and ".join(w for w, a in (("state", again_s), ("reward", again_r)) if not a)
            faults.append(f"after the duplicate action {sent} no {missing} of step {key[1]} came again: a "
                          "learner whose reply was lost waits plant_timeout and loses the trial")
        elif not same(again_s[0], states[0]):
            faults.append(f"after the duplicate action {sent} the state came again changed: {again_s[0].show()} "
                          f"(first {states[0].show()})")
        else:
            ok.append(f"the duplicate action {sent} got reward and state [{key[0]}, {key[1]}] again, unchanged")
    return _verdict("republish", faults, "; ".join(ok))


def check_timing(obs: Observations) -> Verdict:
    """Lock-step: every step answers an action, none comes unasked; real-time: it steps on its own."""
    if obs.mode is None:
        if obs.stalls:
            return Verdict(contract.RULES["timing"], FAIL_, "the plant took no step: " + _faults(obs.stalls))
        return _skip("timing", _not_reached(obs, "the plant was not driven"))
    lost = lost_after_probe(obs)
    # The last stall, when a probe explains it, is that probe's rule's fault (the check stops there).
    faults = list(obs.stalls[:-1] if lost is not None and obs.stalls else obs.stalls)
    if obs.mode == REALTIME:
        hz = _realtime_hz(obs)
        return _verdict("timing", faults, f"real-time: it stepped with no action sent (within {obs.idle:g} s); "
                                          f"{hz:.3g} steps/s" if hz else "real-time")
    for m in obs.states:
        k = m.key()
        if k is None or k[1] < 1 or obs.in_probe(m) is not None:
            continue
        if obs.driven(m.seg, k[0], k[1] - 1, m.t) is None:
            faults.append(f"state {m.show()} came with no action [{k[0]}, {k[1] - 1}, a] sent (a lock-step plant "
                          "steps only on actions)")
    return _verdict("timing", faults, f"lock-step: no step in {obs.idle:g} s without an action; each step answered one")


def _realtime_hz(obs: Observations) -> float | None:
    gaps = []
    for seg in sorted({m.seg for m in obs.states}):
        ts = [m.t for m in obs.states if m.seg == seg and m.key() is not None and m.key()[1] >= 1]
        gaps += [b - a for a, b in zip(ts, ts[1:]) if b > a]
    return 1.0 / statistics.median(gaps) if gaps else None


def check_bounds(obs: Observations) -> Verdict:
    """The observed range per dimension against the learner's tile bounds (WARN when outside)."""
    xs = [m.data[STATE_HEADER:] for m in obs.states if len(m.data) > STATE_HEADER]
    if not xs:
        return _skip("bounds", obs.skipped or "no state arrived")
    n = len(xs[0])
    running = [(m.data[STATE_HEADER:], m.data[2] != contract.STATUS_TERMINATED) for m in obs.states
               if len(m.data) == STATE_HEADER + n]
    lo = [min((x[i] for x, _ in running if math.isfinite(x[i])), default=math.nan) for i in range(n)]
    hi = [max((x[i] for x, _ in running if math.isfinite(x[i])), default=math.nan) for i in range(n)]
    ranges = ", ".join(f"x{i} in [{lo[i]:.6g}, {hi[i]:.6g}]" for i in range(n))
    if obs.low is None or obs.high is None or len(obs.low) != n:
        return Verdict(contract.RULES["bounds"], PASS_, f"observed {ranges} (no bounds given to compare with: "
                                                        "-p task:= or -p low:=/high:=)")
    out, terminal_out = [], []
    for i in range(n):
        for x, nonterminal in running:
            if math.isfinite(x[i]) and not obs.low[i] <= x[i] <= obs.high[i]:
                (out if nonterminal else terminal_out).append(i)
    bounds = ", ".join(f"[{obs.low[i]:.6g}, {obs.high[i]:.6g}]" for i in range(n))
    if out:
        dims = sorted(set(out))
        return Verdict(contract.RULES["bounds"], WARN_,
                       f"observed {ranges}; bounds {bounds}: {len(out)} non-terminal values outside "
                       f"(x{', x'.join(map(str, dims))}; a learner clamps them into the edge tiles)")
    note = (f"; terminal states outside in x{', x'.join(map(str, sorted(set(terminal_out))))} (taken whatever x)"
            if terminal_out else "")
    return Verdict(contract.RULES["bounds"], PASS_, f"observed {ranges} inside {bounds}{note}")


def check_rate(obs: Observations) -> Verdict:
    """Steps per second: lock-step round trips through the checker, or the real-time plant's rate."""
    rule = contract.RULES["rate"]
    if obs.mode == REALTIME:
        hz = _realtime_hz(obs)
        return Verdict(rule, INFO_, f"{hz:.3g} steps/s (real-time, median interval)") if hz else \
            _skip("rate", "too few steps")
    if obs.drive_steps and obs.drive_time > 0:
        return Verdict(rule, INFO_, f"{obs.drive_steps / obs.drive_time:.0f} steps/s ({obs.drive_steps} lock-step "
                                    f"round trips through this checker in {obs.drive_time:.2f} s)")
    return _skip("rate", obs.skipped or "no lock-step round trip timed")


def _name(obs: Observations, name: str) -> str:
    ns = obs.namespace.rstrip("/")
    return f"{ns}/{name}"


#: One check per rule of :data:`sutton_rl.contract.PLANT_RULES`, by id.
CHECKS: dict[str, Callable[[Observations], Verdict]] = {
    "types": check_types,
    "qos": check_qos,
    "reset": check_reset,
    "reset_latency": check_reset_latency,
    "start_state": check_start_state,
    "one_reply": check_one_reply,
    "reply_order": check_reply_order,
    "reward": check_reward,
    "observation": check_observation,
    "status": check_status,
    "applied_action": check_applied_action,
    "stale_action": check_stale_action,
    "bad_action": check_bad_action,
    "republish": check_republish,
    "timing": check_timing,
    "bounds": check_bounds,
    "rate": check_rate,
}


def judge(obs: Observations) -> list[Verdict]:
    """One verdict per contract rule, in the contract's order."""
    missing = [r.id for r in contract.PLANT_RULES if r.id not in CHECKS]
    if missing:
        raise LookupError(f"contract rules without a check: {', '.join(missing)}")
    return [CHECKS[r.id](obs) for r in contract.PLANT_RULES]


def failed(verdicts: Sequence[Verdict]) -> bool:
    """Any rule failed."""
    return any(v.status == FAIL_ for v in verdicts)


def report(obs: Observations, verdicts: Sequence[Verdict]) -> str:
    """The checker's output: a header line, one line per rule, a tally."""
    mode = {LOCKSTEP: "lock-step", REALTIME: "real-time", None: "not driven"}[obs.mode]
    steps = len({(m.seg, m.key()) for m in obs.states if m.key() is not None and m.key()[1] >= 1})
    head = (f"check-plant {obs.namespace or '/'}: {mode}, {len([c for c in obs.resets if c.success])} trials, "
            f"{steps} steps")
    width = max(len(r.id) for r in contract.PLANT_RULES)
    tally = Counter(v.status for v in verdicts)
    tail = ", ".join(f"{tally[s]} {s}" for s in (PASS_, WARN_, FAIL_, INFO_, SKIP_) if tally[s])
    return "\n".join([head, *(v.line(width) for v in verdicts), tail])
