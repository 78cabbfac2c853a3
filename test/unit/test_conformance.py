"""The plant rules of the contract and their checks (sutton_rl.conformance), without ROS.

Every rule of ``contract.PLANT_RULES`` has a check and every check a rule, so a rule
added to the contract without a check fails here. The checks are run on hand-made
observations of a plant: what each one concludes, and on which evidence.
"""

from __future__ import annotations

import math

import pytest

from sutton_rl import conformance as C
from sutton_rl import contract
from sutton_rl.contract import FAIL, INFO, PLANT_RULES, RULES, WARN, Rule


def test_every_contract_rule_has_a_check_and_every_check_a_rule():
    assert set(C.CHECKS) == {r.id for r in PLANT_RULES}
    assert len(RULES) == len(PLANT_RULES), "rule ids are unique"
    assert all(r.level in (FAIL, WARN, INFO) and r.text for r in PLANT_RULES)


def test_a_rule_without_a_check_is_refused(monkeypatch):
    monkeypatch.setattr(contract, "PLANT_RULES", (*PLANT_RULES, Rule("duplicate_action", WARN, "later")))
    with pytest.raises(LookupError, match="contract rules without a check: duplicate_action"):
        C.judge(C.Observations("/x"))


def test_every_check_has_its_say_about_a_plant_never_seen():
    verdicts = C.judge(C.Observations("/x", skipped="no plant"))
    assert [v.rule.id for v in verdicts] == [r.id for r in PLANT_RULES]
    by = {v.rule.id: v for v in verdicts}
    assert by["types"].status == "FAIL" and "no publisher of /x/state" in by["types"].evidence
    assert by["reset"].status == "FAIL" and "no /x/reset service" in by["reset"].evidence
    assert {v.status for k, v in by.items() if k not in ("types", "reset")} == {"SKIP"}
    assert all("no plant" in v.evidence for k, v in by.items() if k not in ("types", "reset", "qos"))
    assert C.failed(verdicts)


def _plant(obs: C.Observations) -> None:
    ep = C.Endpoint("/x/plant", contract.FLOAT64_MULTI_ARRAY, "reliable, volatile")
    obs.state_pubs, obs.reward_pubs = [ep], [ep]
    obs.action_subs = [C.Endpoint("/x/plant", contract.INT64_MULTI_ARRAY, "reliable, volatile")]
    obs.reset_servers = [C.Endpoint("/x/plant", contract.TRIGGER)]


def _lockstep_run(xs, statuses=None, trial=0) -> C.Observations:
    """One answered reset and a lock-step trial through states ``xs`` (action 1 each step)."""
    obs = C.Observations("/x", n_actions=3, low=(-1.2, -0.07), high=(0.5, 0.07), mode=C.LOCKSTEP)
    _plant(obs)
    obs.resets = [C.ResetCall(0, 0.0, True, f"trial={trial}")]
    statuses = statuses or [0] * len(xs)
    t = 1.0
    for step, (x, status) in enumerate(zip(xs, statuses)):
        if step:
            obs.sent.append(C.Sent(t, 0, (trial, step - 1, 1), C.DRIVE))
            t += 0.001
            obs.rewards.append(C.Msg(t, 0, (trial, step, -1.0)))
        obs.states.append(C.Msg(t, 0, (trial, step, status, -1 if step == 0 else 1, *x)))
        t += 0.001
    obs.drive_steps, obs.drive_time = len(xs) - 1, 0.002 * (len(xs) - 1)
    return obs


def _by(obs):
    return {v.rule.id: v for v in C.judge(obs)}


def test_a_clean_lockstep_run_passes():
    by = _by(_lockstep_run([(-0.5, 0.0), (-0.49, 0.01), (-0.47, 0.02)], [0, 0, 2]))
    for rule in ("types", "qos", "reset", "start_state", "one_reply", "reward", "observation", "status",
                 "applied_action", "timing", "bounds"):
        assert by[rule].status == "PASS", by[rule].line()
    assert by["rate"].status == "INFO" and "500 steps/s" in by["rate"].evidence
    assert by["stale_action"].status == "SKIP"  # no probe in this record
    assert "x0 in [-0.5, -0.47]" in by["bounds"].evidence


def test_bounds_warn_for_running_states_only_and_show_the_ranges():
    by = _by(_lockstep_run([(-0.5, 0.0), (-1.3, 0.0), (-0.4, 0.0)]))
    assert by["bounds"].status == "WARN"
    assert "observed x0 in [-1.3, -0.4]" in by["bounds"].evidence and "1 non-terminal values outside (x0" in \
        by["bounds"].evidence
    by = _by(_lockstep_run([(-0.5, 0.0), (0.4, 0.05), (0.517, 0.05)], [0, 0, 1]))
    assert by["bounds"].status == "PASS"
    assert "terminal states outside in x0 (taken whatever x)" in by["bounds"].evidence


def test_reset_must_count_up():
    obs = _lockstep_run([(-0.5, 0.0)])
    obs.resets += [C.ResetCall(1, 2.0, True, "trial=0"), C.ResetCall(2, 3.0, True, "episode=2"),
                   C.ResetCall(3, 4.0, None)]
    v = C.check_reset(obs)
    assert v.status == "FAIL"
    assert "answers trial=0 then trial=0" in v.evidence
    assert "expected 'trial=<k>'" in v.evidence
    assert "not answered" not in v.evidence  # an unanswered call is reset_latency's fault
    v = C.check_reset_latency(obs)
    assert v.status == "FAIL" and "call 4 was not answered within 5 s" in v.evidence


def test_one_reply_pairs_keys_within_a_segment():
    obs = _lockstep_run([(-0.5, 0.0), (-0.49, 0.0), (-0.48, 0.0)])
    obs.rewards[1] = C.Msg(obs.rewards[1].t, 0, (0, 1, -1.0))  # the reward of step 2 says step 1
    v = C.check_one_reply(obs)
    assert v.status == "FAIL"
    assert "reward [0, 1] came 2 times" in v.evidence and "state [0, 2, …] has no reward" in v.evidence
    # The same key in another segment (a plant that repeats trial indices) is another step.
    obs = _lockstep_run([(-0.5, 0.0), (-0.49, 0.0)])
    obs.states.append(C.Msg(9.0, 1, (0, 0, 0, -1, -0.3, 0.0)))
    assert C.check_one_reply(obs).status == "PASS"


def test_observation_length_and_finiteness():
    obs = _lockstep_run([(-0.5, 0.0), (-0.49, math.nan), (-0.48, 0.0, 1.0)])
    v = C.check_observation(obs)
    assert v.status == "FAIL"
    assert "holds NaN or infinity" in v.evidence and "observation of 3 numbers; the first had 2" in v.evidence


def test_status_codes_and_no_step_after_the_end():
    obs = _lockstep_run([(-0.5, 0.0), (-0.49, 0.0), (-0.48, 0.0)], [0, 2, 0])
    v = C.check_status(obs)
    assert v.status == "FAIL" and "stepped on after [0, 1, 2, 1" in v.evidence
    obs = _lockstep_run([(-0.5, 0.0), (-0.49, 0.0)], [0, 3])
    v = C.check_status(obs)
    assert v.status == "FAIL" and "has status 3; allowed 0 running, 1 terminated, 2 truncated" in v.evidence


def test_lockstep_applied_action_and_unasked_steps():
    obs = _lockstep_run([(-0.5, 0.0), (-0.49, 0.0), (-0.48, 0.0)])
    obs.states[2] = C.Msg(obs.states[2].t, 0, (0, 2, 0, 2, -0.48, 0.0))
    v = C.check_applied_action(obs)
    assert v.status == "FAIL" and "says it applied 2; the action sent was [0, 1, 1]" in v.evidence
    obs = _lockstep_run([(-0.5, 0.0), (-0.49, 0.0)])
    obs.states.append(C.Msg(5.0, 0, (0, 2, 0, 1, -0.48, 0.0)))  # no action [0, 1, a] was sent
    obs.rewards.append(C.Msg(5.0, 0, (0, 2, -1.0)))
    v = C.check_timing(obs)
    assert v.status == "FAIL" and "came with no action [0, 1, a] sent" in v.evidence


def _probed(stepped_at: float | None, applied: int = 0) -> C.Observations:
    """A lock-step run probed at step 1 (window 2.0..2.25, confirm at 2.25, closed at 2.5)."""
    obs = _lockstep_run([(-0.5, 0.0), (-0.49, 0.0)])
    probe = C.Probe("stale_action", 0, 0, 1, 2.0, ((1, 1, 1), (0, 0, 1)), 1, confirm=0, t1=2.25, t2=2.5)
    obs.probes.append(probe)
    obs.sent.append(C.Sent(2.25, 0, (0, 1, 0), C.CONFIRM))
    if stepped_at is not None:
        obs.states.append(C.Msg(stepped_at, 0, (0, 2, 0, applied, -0.48, 0.0)))
        obs.rewards.append(C.Msg(stepped_at, 0, (0, 2, -1.0)))
    return obs


def test_a_probe_is_judged_by_when_the_plant_stepped_and_what_it_applied():
    assert C.check_stale_action(_probed(2.3, applied=0)).status == "PASS"  # stepped on the confirmation
    v = C.check_stale_action(_probed(2.1, applied=1))
    assert v.status == "FAIL" and "before the valid action [0, 1, 0] was sent" in v.evidence
    assert C.check_stale_action(_probed(2.3, applied=1)).status == "FAIL"  # late, but the probe's action
    # The steps in a probe window are the probe's business: applied_action and timing leave them alone.
    by = _by(_probed(2.1, applied=1))
    assert by["applied_action"].status == "PASS" and by["timing"].status == "PASS"


def test_realtime_timing_and_rate():
    obs = C.Observations("/x", n_actions=3, mode=C.REALTIME)
    _plant(obs)
    obs.resets = [C.ResetCall(0, 0.0, True, "trial=0")]
    for step in range(11):
        obs.states.append(C.Msg(1.0 + 0.02 * step, 0, (0, step, 0, -1 if step == 0 else 1, 0.0, 0.0)))
        if step:
            obs.rewards.append(C.Msg(1.0 + 0.02 * step, 0, (0, step, -1.0)))
    by = _by(obs)
    assert by["timing"].status == "PASS" and "real-time" in by["timing"].evidence
    assert by["rate"].status == "INFO" and by["rate"].evidence.startswith("50 steps/s")
    assert by["applied_action"].status == "PASS"


def test_the_report_has_one_line_per_rule_and_a_tally():
    obs = _lockstep_run([(-0.5, 0.0), (-0.49, 0.0)])
    verdicts = C.judge(obs)
    text = C.report(obs, verdicts).splitlines()
    assert text[0] == "check-plant /x: lock-step, 1 trials, 1 steps"
    assert len(text) == len(PLANT_RULES) + 2
    assert text[1].startswith("PASS  types ")
    assert text[-1].startswith("11 PASS") and "SKIP" in text[-1]


def test_a_republished_step_in_a_probe_window_is_not_a_second_step():
    """A probe repeats the key of the action that led to the plant's step: re-publishing that step is no fault here."""
    obs = _probed(2.3, applied=0)
    again = [m for m in obs.states if m.key() == (0, 1)][0]
    obs.states.append(C.Msg(2.1, 0, again.data))  # the same state, unchanged, in the window
    obs.rewards.append(C.Msg(2.1, 0, (0, 1, -1.0)))
    assert C.check_one_reply(obs).status == "PASS"
    assert C.check_stale_action(obs).status == "PASS"
    obs.states.append(C.Msg(3.0, 0, again.data))  # ... but outside any window it is a duplicate
    v = C.check_one_reply(obs)
    assert v.status == "FAIL" and "state [0, 1] came 2 times" in v.evidence


# -- issue 18: a plant lost after a probe, reset latency, the order of a step's reply


def _lost_at_bad_action(left: float | None) -> C.Observations:
    """Lock-step, probed at step 1: stale probes answered, then bad-action probes a window apart; then silence."""
    obs = _probed(2.3, applied=0)  # the stale_action window, passed: state [0, 2] at 2.3
    probes = ((0, 2, -1), (0, 2, 2**31), (0, 2, 3), (0, 2), (0, 2, 1, 0))
    obs.probes.append(C.Probe("bad_action", 0, 0, 2, 3.0, probes, 1, confirm=0, t1=4.25, t2=9.25))
    for i, d in enumerate(probes):
        obs.sent.append(C.Sent(3.0 + 0.25 * i, 0, d, "probe:bad_action"))
    obs.sent.append(C.Sent(4.25, 0, (0, 2, 0), C.CONFIRM))
    obs.stalls.append("no state [0, 3, …] within 5 s of action [0, 2, 0]")
    obs.gave_up, obs.gave_up_on, obs.left = 14.25, obs.stalls[-1], left
    return obs


def test_a_plant_that_left_after_a_probe_fails_that_probe_rule_not_timing():
    by = _by(_lost_at_bad_action(left=3.80))  # seen gone after [0, 2] (sent at 3.75), before [0, 2, 1, 0]
    assert by["bad_action"].status == "FAIL", by["bad_action"].line()
    assert by["bad_action"].evidence.startswith("the plant left the graph after the bad_action probe [0, 2] (seen "
                                                "gone 0.05 s after it was sent")
    assert by["timing"].status == "PASS" and by["stale_action"].status == "PASS"
    assert by["republish"].status == "SKIP" and "left the graph after the bad_action probe" in by["republish"].evidence
    assert [r for r, v in by.items() if v.status == "FAIL"] == ["bad_action"]


def test_a_plant_silent_after_a_probe_but_listed_fails_that_probe_rule_naming_all_suspects():
    v = _by(_lost_at_bad_action(left=None))["bad_action"]
    assert v.status == "FAIL"
    assert v.evidence.startswith("the plant stopped answering after the bad_action probes [0, 2, -1], ")
    assert "[0, 2, 1, 0]: no state [0, 3, …] within 5 s" in v.evidence and "still on the graph" in v.evidence


def test_a_stall_with_no_probe_since_the_last_message_stays_a_timing_fault():
    obs = _lockstep_run([(-0.5, 0.0), (-0.49, 0.0)])
    obs.sent.append(C.Sent(3.0, 0, (0, 1, 1), C.DRIVE))
    obs.stalls.append("no state [0, 2, …] within 5 s of action [0, 1, 1]")
    obs.gave_up, obs.left = 13.0, 3.1
    assert C.lost_after_probe(obs) is None
    by = _by(obs)
    assert by["timing"].status == "FAIL" and "no state [0, 2, …] within 5 s" in by["timing"].evidence


def test_a_realtime_plant_lost_inside_a_probe_window_is_the_probe_rule():
    obs = C.Observations("/x", n_actions=3, mode=C.REALTIME)
    _plant(obs)
    obs.resets = [C.ResetCall(0, 0.0, True, "trial=0", answered=0.01)]
    for step in range(6):  # 50 steps/s; the probes go out at 1.05, the plant's last state at 1.1
        obs.states.append(C.Msg(1.0 + 0.02 * step, 0, (0, step, 0, -1 if step == 0 else 0, 0.0, 0.0)))
    obs.probes.append(C.Probe("stale_action", 0, 0, 2, 1.05, ((1, 2, 2),), 2, 0, t1=1.5, t2=1.5))
    obs.sent.append(C.Sent(1.05, 0, (1, 2, 2), "probe:stale_action"))
    obs.stalls.append("no state after [0, 5, …] within 5 s (real-time)")
    obs.gave_up, obs.left = 11.5, 1.3
    by = _by(obs)
    assert by["stale_action"].status == "FAIL" and "left the graph after the stale_action probe [1, 2, 2]" in \
        by["stale_action"].evidence
    assert by["timing"].status == "PASS"


def test_reset_latency_warns_above_the_fraction_and_fails_beyond_the_timeout():
    assert contract.RESET_LATENCY_WARN_FRACTION == 0.5  # docs/TOPICS.md says so
    obs = _lockstep_run([(-0.5, 0.0), (-0.49, 0.0)])
    obs.resets[0].answered = 0.01  # the start state came at 1.0: a latency of 1 s of 5
    v = C.check_reset_latency(obs)
    assert v.status == "PASS" and "at most 1 s (warning above 2.5 s, timeout 5 s)" in v.evidence
    obs.states.append(C.Msg(13.0, 1, (1, 0, 0, -1, -0.4, 0.0)))
    obs.resets.append(C.ResetCall(1, 10.0, True, "trial=1", answered=13.01))  # 3 s late (issue 18's plant)
    v = C.check_reset_latency(obs)
    assert v.status == "WARN", v.line()
    assert "call 2: answered after 3.01 s, later than 0.5 of the timeout 5 s" in v.evidence
    obs.timeout = 2.5  # the same plant for a learner with plant_timeout 2.5 s
    v = C.check_reset_latency(obs)
    assert v.status == "FAIL" and "later than the timeout 2.5 s (a learner with that plant_timeout aborts" in \
        v.evidence
    # The start state counts when it is the later one (the learner waits for it).
    obs.timeout = 5.0
    obs.resets[1].answered = 10.2
    v = C.check_reset_latency(obs)
    assert v.status == "WARN" and "call 2: its start state came after 3.00 s" in v.evidence
    assert C.check_reset(obs).status == "PASS"


def _timed(order: str) -> C.Observations:
    """A lock-step run whose messages carry source timestamps: reward then state, or state then reward."""
    obs = _lockstep_run([(-0.5, 0.0), (-0.49, 0.0), (-0.48, 0.0)])
    base = 10**18
    states = {m.key(): m for m in obs.states}
    obs.states = [C.Msg(m.t, m.seg, m.data, base + 1000 * m.key()[1] + (0 if order == "state_first" else 10))
                  for m in obs.states]
    # Arrival order says nothing: the rewards arrive after the states in both records.
    obs.rewards = [C.Msg(states[m.key()].t + 0.5, m.seg, m.data,
                         base + 1000 * m.key()[1] + (10 if order == "state_first" else 0)) for m in obs.rewards]
    return obs


def test_reply_order_is_judged_by_source_timestamps_not_arrival():
    v = C.check_reply_order(_timed("reward_first"))
    assert v.status == "PASS" and "2 steps: each reward written before its state" in v.evidence
    v = C.check_reply_order(_timed("state_first"))
    assert v.status == "WARN", v.line()
    assert "state [0, 1, 0, 1, -0.49, 0] was written 1e-05 ms before its reward [0, 1, -1]" in v.evidence
    assert "(2 of 2 steps; by the writers' source timestamps)" in v.evidence
    obs = _timed("reward_first")  # a reward keyed with the step before (one_reply's fault): not judged here
    obs.rewards[1] = C.Msg(obs.rewards[1].t, 0, (0, 1, -1.0), obs.rewards[1].src)
    v = C.check_reply_order(obs)
    assert v.status == "SKIP" and "do not pair one to one by key (see one_reply)" in v.evidence
    v = C.check_reply_order(_lockstep_run([(-0.5, 0.0), (-0.49, 0.0)]))  # no timestamps: not judged
    assert v.status == "SKIP" and "no source timestamps" in v.evidence


def test_check_plant_refuses_its_parameters_in_the_ranges_its_descriptors_state():
    """Issue 18, item 11: the config said 'seconds in (0, 3600]' while the descriptors refused below 0.001."""
    from sutton_rl.plant_observations import RANGES, CheckConfig

    for name, (low, high) in RANGES.items():
        CheckConfig(**{name: low})
        CheckConfig(**{name: high})  # both ends are allowed: the ranges are closed
        word = "an integer" if isinstance(low, int) else "seconds"
        below = low - 1 if isinstance(low, int) else low / 2
        for bad in (below, high + 1, *(() if isinstance(low, int) else (math.nan,))):
            shown = f"{low}, {high}" if isinstance(low, int) else f"{low:g}, {high:g}"
            with pytest.raises(ValueError, match=rf"^{name} = .* is invalid: {word} in \[{shown}\]$"):
                CheckConfig(**{name: bad})
