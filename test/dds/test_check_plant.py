"""``sutton-rl check-plant`` against real plant processes over DDS.

* The three project plants (lock-step, and mountain car real-time), the contract plant and
  the unclipped mountain car: every rule PASS (INFO for the rate), exit 0.
* Each deliberately broken plant of ``test/support/broken_plants.py`` FAILs with its rule
  and nothing else (exit 1); the one whose x leaves the bounds only WARNs (exit 0).
* No plant at all: ``types`` and ``reset`` FAIL, the rest is SKIPped; a bad parameter is
  refused in one line (exit 2).

All plants start at once, each in its own namespace; the checkers run a few at a time
(each takes a few seconds: discovery, a 1 s idle window, the probe windows).
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

pytestmark = pytest.mark.requires_ros

pytest.importorskip("rclpy")

from sutton_rl.contract import PLANT_RULES  # noqa: E402
from sutton_rl.processes import start, stop_all  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
SUPPORT = ROOT / "test" / "support"
sys.path.insert(0, str(SUPPORT))
from broken_plants import ENDS_PLANT, FAULTS  # noqa: E402

CLI = [sys.executable, "-m", "sutton_rl.apps.cli"]
MC_BOUNDS = ["-p", "n_actions:=3", "-p", "low:=[-1.2,-0.07]", "-p", "high:=[0.5,0.07]"]

#: name -> (plant command after the interpreter, checker parameters)
CORRECT = {
    "mountain_car": (CLI[1:] + ["plant", "--ros-args", "-p", "task:=mountain_car", "-p", "max_steps:=20"],
                     ["-p", "task:=mountain_car"]),
    "puddle_world": (CLI[1:] + ["plant", "--ros-args", "-p", "task:=puddle_world", "-p", "max_steps:=20"],
                     ["-p", "task:=puddle_world"]),
    "acrobot": (CLI[1:] + ["plant", "--ros-args", "-p", "task:=acrobot", "-p", "max_steps:=20"],
                ["-p", "task:=acrobot"]),
    "realtime": (CLI[1:] + ["plant", "--ros-args", "-p", "task:=mountain_car", "-p", "mode:=realtime",
                            "-p", "rate_hz:=50.0", "-p", "max_steps:=30"],
                 ["-p", "task:=mountain_car", "-p", "steps:=20"]),
    "contract_plant": ([str(SUPPORT / "contract_plant.py"), "--ros-args", "-p", "max_steps:=20"],
                       ["-p", "task:=mountain_car"]),
    "unclipped": ([str(SUPPORT / "unclipped_plant.py"), "--ros-args"], ["-p", "task:=mountain_car"]),
}
BROKEN = {f"broken_{f}": ([str(SUPPORT / "broken_plants.py"), "--ros-args", "-p", f"fault:={f}"], MC_BOUNDS)
          for f in FAULTS}
#: Our plant answering its second reset 3 s late (issue 18): checked with the default timeout
#: (5 s: a WARN above half of it) and with 2.5 s (a FAIL: a learner would abort the trial).
LATE = [str(SUPPORT / "faulty_plants.py"), "--ros-args", "-p", "task:=mountain_car", "-p", "max_steps:=20",
        "-p", "delay_reset:=1", "-p", "delay_s:=3.0"]
SLOW = {"late_reset": (LATE, ["-p", "task:=mountain_car"]),
        "late_reset_short": (LATE, ["-p", "task:=mountain_car", "-p", "timeout:=2.5"])}
#: Checkers running at once (each a process with rclpy; the machine may have 2 cores).
PARALLEL = 5


def _parse(out: str) -> dict[str, str]:
    rules = {r.id for r in PLANT_RULES}
    got = {}
    for line in out.splitlines():
        parts = line.split(maxsplit=2)
        if len(parts) >= 2 and parts[1] in rules and parts[0] in ("PASS", "WARN", "FAIL", "INFO", "SKIP"):
            got[parts[1]] = parts[0]
    return got


@pytest.fixture(scope="module")
def checked(tmp_path_factory) -> dict[str, tuple[int, str, dict[str, str]]]:
    """Every plant above checked once: name -> (exit status, output, rule -> status)."""
    tmp = tmp_path_factory.mktemp("check_plant")
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    tag = os.getpid()
    cases = {**CORRECT, **BROKEN, **SLOW}
    plants = [start([sys.executable, *cmd, "-r", f"__ns:=/chk_{tag}_{name}"], tmp / f"{name}.plant.log",
                    env=env, cwd=ROOT) for name, (cmd, _) in cases.items()]

    def check(name: str, params: list[str]) -> tuple[int, str]:
        # Every plant here puts all its endpoints up, so a long wait ends as soon as they are:
        # the ~25 plants start at once, and on 2 loaded cores one may take over 10 s (the default).
        wait = [] if any(p.startswith("wait:=") for p in params) else ["-p", "wait:=60.0"]
        cmd = [*CLI, "check-plant", "--ros-args", "-r", f"__ns:=/chk_{tag}_{name}", *params, *wait]
        # Generous: on a loaded machine discovery alone can take several seconds.
        proc = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=ROOT, timeout=180)
        return proc.returncode, proc.stdout + proc.stderr

    out: dict[str, tuple[int, str, dict[str, str]]] = {}
    started = time.monotonic()
    try:
        jobs = {**{n: p for n, (_, p) in cases.items()},
                "nothing": ["-p", "wait:=2.0"]}  # a namespace with no plant
        with ThreadPoolExecutor(PARALLEL) as pool:
            futures = {name: pool.submit(check, name, params) for name, params in jobs.items()}
            for name, fut in futures.items():
                rc, text = fut.result()
                out[name] = (rc, text, _parse(text))
    finally:
        stop_all(plants)
    print(f"{len(out)} checks in {time.monotonic() - started:.1f} s")
    return out


def _explain(name: str, result: tuple[int, str, dict[str, str]]) -> str:
    return f"check-plant of {name} (exit {result[0]}):\n{result[1]}"


@pytest.mark.parametrize("name", sorted(CORRECT))
def test_a_contract_plant_passes_every_rule(checked, name):
    rc, text, got = checked[name]
    assert set(got) == {r.id for r in PLANT_RULES}, _explain(name, checked[name])
    # The unclipped plant was written from docs/TOPICS.md before the resend rule: it drops a
    # duplicate action (no re-published reply), which the republish rule WARNs about (exit 0).
    want = {"rate": "INFO", **({"republish": "WARN"} if name == "unclipped" else {})}
    wrong = {rule: s for rule, s in got.items() if s != want.get(rule, "PASS")}
    assert not wrong and rc == 0, _explain(name, checked[name])
    mode = "real-time" if name == "realtime" else "lock-step"
    assert f": {mode}, 3 trials" in text.splitlines()[0]


@pytest.mark.parametrize("fault", sorted(f for f in FAULTS if FAULTS[f][0] and f not in ENDS_PLANT))
def test_a_broken_plant_fails_its_rule_and_nothing_else(checked, fault):
    rule = FAULTS[fault][0]
    rc, text, got = checked[f"broken_{fault}"]
    assert set(got) == {r.id for r in PLANT_RULES}, _explain(fault, checked[f"broken_{fault}"])
    failed = sorted(r for r, s in got.items() if s == "FAIL")
    assert failed == [rule], _explain(fault, checked[f"broken_{fault}"])
    # reply_order judges the pairs one_reply finds: with one_reply broken it is not judged.
    skip = {"reply_order"} if rule == "one_reply" else set()
    others = {r: s for r, s in got.items() if r != rule and s not in ("PASS", "INFO") and not (r in skip and s == "SKIP")}
    assert not others and rc == 1, _explain(fault, checked[f"broken_{fault}"])


def test_correct_broken_plants_pass_and_bounds_only_warn(checked):
    rc, text, got = checked["broken_none"]
    assert rc == 0 and all(s in ("PASS", "INFO") for s in got.values()), _explain("broken_none", checked["broken_none"])
    rc, text, got = checked["broken_beyond_bounds"]
    assert got["bounds"] == "WARN" and rc == 0, _explain("beyond_bounds", checked["broken_beyond_bounds"])
    assert all(s in ("PASS", "INFO") for r, s in got.items() if r != "bounds")
    line = next(ln for ln in text.splitlines() if ln.startswith("WARN"))
    assert "observed x0 in [" in line and "outside" in line and "edge tiles" in line


def test_a_plant_that_does_not_republish_only_warns(checked):
    rc, text, got = checked["broken_no_republish"]
    assert got["republish"] == "WARN" and rc == 0, _explain("no_republish", checked["broken_no_republish"])
    assert all(s in ("PASS", "INFO") for r, s in got.items() if r != "republish")
    line = next(ln for ln in text.splitlines() if ln.startswith("WARN"))
    assert "no state and reward of step" in line and "loses the trial" in line


def test_no_plant_fails_types_and_reset_and_skips_the_rest(checked):
    rc, text, got = checked["nothing"]
    assert rc == 1, text
    assert got["types"] == "FAIL" and got["reset"] == "FAIL", text
    assert {s for r, s in got.items() if r not in ("types", "reset", "bounds")} == {"SKIP"}, text


def test_the_evidence_names_what_was_seen(checked):
    text = checked["mountain_car"][1]
    assert "trial=0, 1, 2 from 3 calls" in text
    assert "3 trials ended, no step after the end and ignored an action after it" in text
    assert "ignored [0, 3, -1], [0, 3, 2147483648], [0, 3, 3], [0, 3], [0, 3, 1, 0]" in text
    assert "lock-step: no step in 1 s without an action" in text
    assert "got reward and state [0, " in text and "again, unchanged" in text  # republish
    assert "steps/s" in next(ln for ln in text.splitlines() if ln.startswith("INFO  rate"))
    rt = checked["realtime"][1]
    assert "real-time: it stepped with no action sent" in rt and "steps/s (real-time, median interval)" in rt


def test_a_bad_parameter_is_refused_in_one_line():
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.run([*CLI, "check-plant", "--ros-args", "-p", "policy:=smart"], capture_output=True,
                          text=True, env=env, cwd=ROOT, timeout=60)
    assert proc.returncode == 2
    assert proc.stderr.strip() == "sutton-rl check-plant: policy = 'smart' is invalid: one of random, zero"



def test_a_plant_that_dies_on_a_probe_fails_that_probe_rule_saying_it_left(checked):
    """Issue 18: such a plant got PASS bad_action, then FAIL timing: no state [0, 4, …] within 5 s."""
    result = checked["broken_crash_bad_action"]
    rc, text, got = result
    assert rc == 1 and sorted(r for r, s in got.items() if s == "FAIL") == ["bad_action"], _explain("crash", result)
    line = next(ln for ln in text.splitlines() if ln.startswith("FAIL  bad_action"))
    # It dies on [0, t] (the first malformed probe); the graph may show it gone only after the
    # next probe went out (a window later), the other malformed one [0, t, 1, 0].
    assert re.search(r"the plant left the graph after the bad_action probe \[0, \d+(, 1, 0)?\] \(seen gone", line), \
        _explain("crash", result)
    assert got["timing"] == "PASS" and got["republish"] == "SKIP", _explain("crash", result)


def test_a_late_reset_warns_and_one_later_than_the_timeout_fails(checked):
    result = checked["late_reset"]
    rc, text, got = result
    assert rc == 0 and got["reset_latency"] == "WARN", _explain("late_reset", result)
    assert all(s in ("PASS", "INFO") for r, s in got.items() if r != "reset_latency"), _explain("late_reset", result)
    assert re.search(r"call 2: (answered|its start state came) after 3\.\d\d s, later than 0\.5 of the timeout 5 s",
                     text), _explain("late_reset", result)
    result = checked["late_reset_short"]
    rc, text, got = result
    assert rc == 1 and sorted(r for r, s in got.items() if s == "FAIL") == ["reset_latency"], \
        _explain("late_reset_short", result)
    assert re.search(r"call 2: (answered|its start state came) after 3\.\d\d s, later than the timeout 2\.5 s",
                     text), _explain("late_reset_short", result)


def test_a_state_written_before_its_reward_warns_by_source_timestamps(checked):
    result = checked["broken_state_first"]
    rc, text, got = result
    assert rc == 0 and got["reply_order"] == "WARN", _explain("state_first", result)
    assert all(s in ("PASS", "INFO") for r, s in got.items() if r != "reply_order"), _explain("state_first", result)
    line = next(ln for ln in text.splitlines() if ln.startswith("WARN  reply_order"))
    assert "was written" in line and "before its reward" in line and "by the writers' source timestamps" in line
    # ... and a plant that writes the reward first passes it (every correct plant above does too).
    assert "each reward written before its state" in checked["contract_plant"][1]
