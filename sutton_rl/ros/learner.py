"""The learner node: tile-coding Sarsa(λ) over the topic contract of docs/TOPICS.md.

``ros2 run sutton_rl learner`` (or ``sutton-rl learner`` without ROS installed) starts it.
The node only converts messages and calls :class:`sutton_rl.learner.Learner`, which pairs
``state`` with ``reward`` by ``(trial, step)`` and runs the compiled step kernel; per
step it publishes a' before it learns, so learning overlaps the plant's step.

Parameters (all declared with descriptors; ``config_file``/``variant`` give the defaults
of the others and are fixed at start-up, the others are fixed during a run and may change
between runs):  see :data:`sutton_rl.learner.PARAMETER_DOCS`, plus ``autostart`` (start a
run as soon as a plant is found) and ``exit_on_done`` (exit after the run).

Services ``start_run`` / ``stop_run`` (std_srvs/Trigger) start a run with the current
parameters and stop it (the trial in progress is reported as aborted).

**A run is right or it shows.**  Every message is validated before it is acted on (a
dropped one changes nothing; a malformed start state cannot begin a trial).  A ``reset``
that does not start the trial it was made for fails that trial, reported as aborted with 0
steps: one given up on after ``plant_timeout`` and made again (the plant may answer both
and draw two start states), one answered with a trial index other than one more than the
last trial's, or whose start state is another trial's.  The run then no longer follows its
seed's streams, and a sweep discards it and runs it again (:attr:`LearnerNode.failed_resets`
counts them).  A lost message costs a step, not a trial: after
:func:`sutton_rl.contract.resend_after` s without the step's reply the learner publishes
its last action again (a lock-step plant steps on it, or re-publishes the reply it lost).
A new plant (first seen, restarted, rebuilt between runs: its ``state`` writers changed) is
reset only after :data:`sutton_rl.contract.DISCOVERY_SETTLE_S`, so that its first start
state does not go out before its writer knows this node's reader.

**Test hook.**  ``SUTTON_RL_TEST_STEP_DELAY=<seconds>`` in the environment makes the node
sleep that long before each step's decision (:data:`STEP_DELAY_ENV`): a learner slow on
purpose, for the test of a real-time plant with a learner that cannot keep up
(test/dds/test_realtime_pair.py).  It is not a parameter and has no other use.

**Lease.**  With ``lease_timeout`` > 0 (a sweep manager sets it with the run's parameters)
the run is stopped when no message came on ``lease`` for that long: the manager that
started it is gone, and the pair is free for the next one.  It holds for one run: the
learner sets it back to 0 when the run ends.
"""

from __future__ import annotations

import math
import os
import sys
import time
from enum import Enum

import numpy as np
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.parameter import Parameter
from std_msgs.msg import Float64MultiArray, Int64MultiArray, String
from std_srvs.srv import Trigger

from sutton_rl import contract
from sutton_rl.contract import parse_reset_answer, resend_after
from sutton_rl.core.config import ConfigError
from sutton_rl.core.records import (
    DIVERGED,
    END_NAMES,
)
from sutton_rl.learner import (
    PARAMETER_DOCS,
    Learner,
    LearnerConfig,
    MessageRejected,
    TrialRecord,
    learner_config,
    save_weights,
)
from sutton_rl.ros.discovery import OtherLearners, SettleWait, Verdict, other_learners, writer_ids
from sutton_rl.ros.learner_outputs import RunOutputs, float64_payload
from sutton_rl.ros.learner_params import declare_parameters, help_text, parameter_values
from sutton_rl.ros.learner_views import LearnerViews
from sutton_rl.ros.main import FLUSH_TIMEOUT_S, TEARDOWN_TIMEOUT_S, output_not_written
from sutton_rl.ros.params import check_command_line, command_line_fqn, given_flag
from sutton_rl.ros.qos import STEP_QOS, profile

PROG = "sutton-rl learner"
#: The learner's state and reward readers: the contract's profile with a queue sized to a
#: flood (reader-side history: which publishers match is unchanged).
READER_QOS = profile(contract.Qos(contract.STEP_QOS.reliability, contract.STEP_QOS.durability,
                                  contract.STEP_READER_DEPTH))
#: The topic a sweep manager's heartbeat comes on (relative: the pair's namespace).
LEASE_TOPIC = "lease"
#: A test hook, not a parameter: seconds the node sleeps before each step's decision (a learner
#: slow on purpose, e.g. against a real-time plant: test/dds/test_realtime_pair.py). Unset or 0: none.
STEP_DELAY_ENV = "SUTTON_RL_TEST_STEP_DELAY"


def step_delay() -> float:
    """The :data:`STEP_DELAY_ENV` delay in seconds (0 unless set to a number in (0, 10])."""
    try:
        value = float(os.environ.get(STEP_DELAY_ENV, "0") or 0)
    except ValueError:
        return 0.0
    return value if 0 < value <= 10 else 0.0


#: Start states kept while the reset answer that says which is ours is awaited (a flood of
#: valid-looking ones of many trials cannot grow this without bound).
EARLY_STARTS = 8


class Phase(Enum):
    """Where the node is in a run."""

    IDLE = "idle"  # no run
    WAIT_PLANT = "wait_plant"  # a run, but no plant (reset service / topics) found yet
    WAIT_RESET = "wait_reset"  # reset called, its answer not yet in
    RUNNING = "running"  # in a trial (or awaiting its start state)


class LearnerNode(Node):
    """ROS face of :class:`~sutton_rl.learner.Learner`; see the module docstring."""

    #: A managed (lifecycle) learner is :class:`sutton_rl.ros.learner_lifecycle.ManagedLearnerNode`.
    MANAGED = False

    def __init__(self, *, context=None, node_name: str = "learner", namespace: str | None = None, **kw) -> None:
        super().__init__(node_name, context=context, namespace=namespace, **kw)
        self.config: LearnerConfig = declare_parameters(self)  # start-up check: raises ConfigError
        if bool(self.get_parameter("managed").value) != self.MANAGED:
            raise ConfigError(f"managed = {str(not self.MANAGED).lower()} is not allowed for {type(self).__name__}; "
                              "allowed: the learner program picks ManagedLearnerNode for managed:=true")
        self.add_on_set_parameters_callback(self._on_set_parameters)

        # Raw subscriptions: the two arrays are read straight from the CDR bytes (see
        # float64_payload), which saves building two message objects per message.
        self._state_sub = self.create_subscription(Float64MultiArray, "state", self._on_state, READER_QOS, raw=True)
        self._reward_sub = self.create_subscription(Float64MultiArray, "reward", self._on_reward, READER_QOS,
                                                    raw=True)
        self._lease_sub = self.create_subscription(String, LEASE_TOPIC, self._on_lease, STEP_QOS, raw=True)
        self._action_pub = self.create_publisher(Int64MultiArray, "action", STEP_QOS)
        self._out = RunOutputs(self)
        self.views = LearnerViews(self)  # value_image, value_image_scaled, learning_curve
        self._reset = self.create_client(Trigger, "reset")
        self.create_service(Trigger, "start_run", self._srv_start)
        self.create_service(Trigger, "stop_run", self._srv_stop)

        self.learner: Learner | None = None
        self.phase = Phase.IDLE
        self.runs_done = 0
        self.finished = False  # set when exit_on_done and the run is over
        self._since = time.monotonic()  # when the node last heard from the plant / asked it
        self._pending = None  # the reset call in flight
        self._action = Int64MultiArray()
        self._warned: dict[str, float] = {}
        #: Messages dropped (with the reason logged, at most once a second per kind), by topic.
        self.dropped: dict[str, int] = {"state": 0, "reward": 0}
        self._early: dict[int, np.ndarray] = {}  # start states kept until the answer says which is ours
        self._expected: int | None = None  # the plant trial the next reset must answer (None: not known)
        self._retry_at = -math.inf  # a refused reset is made again from then on
        self._settle = SettleWait()  # when a new plant's state writers may know this node's readers
        self._sent_at = -math.inf  # when the last action was published (or resent)
        self._lease_at = -math.inf  # when the manager's lease last came
        self._clean = True  # no trial of the run in progress was aborted (so far it follows its seed)
        self._given_up = False  # a reset call was given up on before its trial began: its start state may still come
        self._call_began = False  # the trial of the reset call in flight has begun
        #: Resets that failed the trial they were for (see the module docstring); actions resent.
        self.failed_resets = 0
        self.resends = 0
        #: Runs refused because another learner serves start_run in this namespace.
        self.refused_runs = 0
        self._alone = False  # this run's check for other learners passed
        self._others = OtherLearners()
        #: A managed learner's deactivate holds the run between steps (``learner_lifecycle``).
        self.paused = False
        self._held = False  # a step was ready while paused: it is decided on resume
        self._moved_on = False  # the plant stepped on while paused (real time): the trial cannot go on
        self._test_delay = step_delay()
        period = min(0.05, self.config.plant_timeout / 5)
        # The watchdog keeps wall time on a steady clock whatever the node's clock: with
        # use_sim_time a stalled /clock would stop a ROS-time timer, and a dead plant with it.
        self._watchdog = self.create_timer(period, self._tick, clock=Clock(clock_type=ClockType.STEADY_TIME))
        if self.get_parameter("autostart").value and not self.MANAGED:
            self.start_run()

    # -- parameters -------------------------------------------------------------------
    def _on_set_parameters(self, params) -> SetParametersResult:
        if self.phase is not Phase.IDLE and any(p.name in PARAMETER_DOCS for p in params):
            return SetParametersResult(
                successful=False, reason="parameters are fixed during a run: call stop_run first, or wait for its end"
            )
        try:
            learner_config(parameter_values(self, params))
        except (ConfigError, ValueError, TypeError) as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    # -- run control ------------------------------------------------------------------
    def start_run(self) -> tuple[bool, str]:
        """Start a run with the current parameters; ``(ok, message)``."""
        if self.phase is not Phase.IDLE:
            return False, f"a run is in progress ({self.phase.value}); call stop_run first"
        try:
            self.config = learner_config(parameter_values(self))
            self.learner = self._new_learner()
        except (ConfigError, OSError, ValueError) as exc:
            self.get_logger().error(f"cannot start a run: {exc}")
            return False, str(exc)
        self._out.run_config(self.config)
        self.phase = Phase.WAIT_PLANT
        self._since = self._lease_at = time.monotonic()
        self._expected = None  # the first reset of a run may answer any trial
        self._retry_at = -math.inf
        # A wait cut short by a stopped run does not count for this one.
        self._settle.new_run(contract.parse_writer_ids(str(self.get_parameter("replaced_writers").value)))
        self._clean = True
        self._alone = bool(self.get_parameter("allow_other_learners").value)
        self._others = OtherLearners()
        c = self.config
        self.get_logger().info(
            f"run {c.run}: {c.task.name}, {c.trials or 'unlimited'} trials, alpha={c.agent.alpha} "
            f"lambda={c.agent.lam} epsilon={c.agent.epsilon} trace={c.agent.trace} seed={c.seed}"
            + (" (evaluation: greedy, learning frozen)" if c.evaluate else "")
        )
        self._request_reset()
        return True, f"run {c.run} started"

    def _new_learner(self) -> Learner:
        """The tables of a new run (a managed learner builds them at configure)."""
        return Learner(self.config)

    def stop_run(self) -> tuple[bool, str]:
        """Stop the run; the trial in progress is reported as aborted."""
        if self.phase is Phase.IDLE or self.learner is None:
            return False, "no run in progress"
        self._cancel_reset()
        rec = self.learner.abort()
        if rec is not None:
            self._publish_trial(rec)
        self._finish_run()
        return True, "run stopped"

    def _srv_start(self, request, response):
        response.success, response.message = self.start_run()
        return response

    def _srv_stop(self, request, response):
        response.success, response.message = self.stop_run()
        return response

    def _finish_run(self) -> None:
        learner = self.learner
        assert learner is not None
        if self.context.ok():
            self.views.flush()  # the whole curve, if its last trial's was held back
        w = learner.weights()
        self._publish_weights(w)
        if self.config.weights_out:
            try:
                save_weights(self.config.weights_out, w, self.config)
            except OSError as exc:  # WriteFailed: one line (path, free bytes, what); the exit status is 3
                output_not_written(self, str(exc))
        if self.context.ok():  # after a signal rosout is gone
            self.get_logger().info(f"run {self.config.run} done: {learner.trials_done} trials")
        self.phase = Phase.IDLE
        self.runs_done += 1
        self._clear_run_options()
        if self.get_parameter("exit_on_done").value:
            self.finished = True

    def _clear_run_options(self) -> None:
        # A lease is the run's (its manager sets it with the run's parameters): a run started
        # later by hand is not stopped for want of a manager.  So are the replaced writers.
        once = [Parameter(name, value=off) for name, off in (("lease_timeout", 0.0), ("replaced_writers", ""))
                if self.get_parameter(name).value]
        if once and not all(r.successful for r in self.set_parameters(once)):
            self.get_logger().warning(f"could not clear {[p.name for p in once]} after run {self.config.run}")

    def _alone_here(self, now: float) -> bool:
        """No other learner serves ``start_run`` in this namespace (checked before a run's first reset).

        See :class:`sutton_rl.ros.discovery.OtherLearners`: one listed is waited for, then the
        run is refused in one line (the node lives, idle).
        """
        verdict, line = self._others.check(other_learners(self), now, self.get_namespace(), self.config.run)
        if line is not None:
            # One call site per severity: rclpy's logger refuses a call site whose severity changes.
            if verdict is Verdict.REFUSE:
                self.get_logger().error(line)
            elif verdict is Verdict.WAIT:
                self.get_logger().warning(line)
            else:
                self.get_logger().info(line)
        if verdict is Verdict.ALONE:
            self._alone = True
            return True
        if verdict is Verdict.WAIT:
            self.phase = Phase.WAIT_PLANT
            self._retry_at = now + 0.5
            return False
        self.refused_runs += 1
        self.phase = Phase.IDLE
        self.learner = None
        self._clear_run_options()
        if self.get_parameter("exit_on_done").value:
            self.finished = True
        return False

    # -- the plant's reset ------------------------------------------------------------
    def _plant_found(self) -> bool:
        # The start state is published once, volatile: ask only when its publisher is matched.
        return (
            self._reset.service_is_ready()
            and self._state_sub.get_publisher_count() > 0
            and self._reward_sub.get_publisher_count() > 0
            and self._action_pub.get_subscription_count() > 0
        )

    def _settled(self, now: float) -> bool:
        """Every ``state`` writer on the graph was seen ``DISCOVERY_SETTLE_S`` ago (or the wait is over).

        See :class:`sutton_rl.ros.discovery.SettleWait`; until then the watchdog looks again at
        the time it says.
        """
        ready, again, line = self._settle.check(writer_ids(self, self._state_sub.topic_name), now)
        if line is not None:
            self.get_logger().info(line)
        if not ready:
            self._retry_at = again
        return ready

    def _request_reset(self) -> None:
        if not self._plant_found():
            if self.phase is not Phase.WAIT_PLANT or self._settle.writers:
                self.get_logger().info("waiting for a plant (reset service, state/reward/action topics)")
            self._settle.forget()
            self.phase = Phase.WAIT_PLANT
            return
        if not self._settled(time.monotonic()):
            self.phase = Phase.WAIT_PLANT
            return
        if not self._alone and not self._alone_here(time.monotonic()):
            return
        self._cancel_reset()  # the last trial's call, if its answer never came (the trial began at its start state)
        self.phase = Phase.WAIT_RESET
        self._since = time.monotonic()
        self._early.clear()
        self._call_began = False
        self._pending = self._reset.call_async(Trigger.Request())
        self._pending.add_done_callback(self._on_reset_done)

    def _cancel_reset(self) -> None:
        if self._pending is not None and not self._pending.done():
            self._reset.remove_pending_request(self._pending)
            # Its start state may still come when its trial had not begun from it.
            self._given_up = not self._call_began
        self._pending = None

    def _on_reset_done(self, future) -> None:
        if future is not self._pending or self.phase not in (Phase.WAIT_RESET, Phase.RUNNING):
            return  # an answer to a call given up on (its trial was failed then)
        self._pending = None
        try:
            response = future.result()
        except Exception as exc:  # noqa: BLE001 - the call itself failed: nothing was drawn that we know of
            self._refused(f"reset failed: {type(exc).__name__}: {exc}")
            return
        if not response.success:
            # The plant says it started nothing: asking again is safe (after a pause).
            self._refused(f"reset refused: {str(response.message)[:200]!r}")
            return
        try:
            trial = parse_reset_answer(response.message)
        except ValueError as exc:
            # Answered success, so a start state was probably drawn: which trial is ours is unknown.
            self._fail_trial(str(exc))
            return
        if self.phase is Phase.RUNNING:  # begun at its start state, before this answer
            if trial != self.learner.plant_trial:
                self._fail_trial(f"reset answered trial {trial}, but the start state was of trial "
                                 f"{self.learner.plant_trial}: is a second plant or a second learner in this "
                                 "namespace?")
            return
        if self._expected is not None and trial != self._expected:
            self._fail_trial(f"reset answered trial {trial}; expected {self._expected} (one more than the last "
                             "trial): did another learner reset this plant, or did the plant restart?")
            return
        start = self._early.pop(trial, None)
        self._early.clear()
        self._given_up = False  # the answer said which trial: a late start state is told apart from here on
        self._begin(trial, start)

    def _refused(self, why: str) -> None:
        self._warn("reset", f"{why}; asking again in {self._retry_s():.2f} s")
        self.phase = Phase.WAIT_PLANT
        self._retry_at = time.monotonic() + self._retry_s()

    def _retry_s(self) -> float:
        return resend_after(self.config.plant_timeout)

    def _fail_trial(self, why: str) -> None:
        """The reset made for the current trial did not start it as the run's streams say: fail the trial.

        Reported aborted (0 steps if it had not begun), so the run shows it; the next trial
        begins with a new reset whose answer may be any trial (the run's count is lost).
        """
        self._cancel_reset()
        learner = self.learner
        rec = learner.abort() if learner.in_trial else None
        if rec is None:
            rec = learner.abort_unstarted()
        self.failed_resets += 1
        self._expected = None
        self.get_logger().warning(
            f"{why}: trial {rec.trial} aborted after {rec.steps} steps; this run no longer follows its seed's "
            "streams (a sweep discards it and runs it again)")
        self._publish_trial(rec)
        if learner.done:
            self._finish_run()
            return
        self._request_reset()

    def _begin(self, trial: int, start: np.ndarray | None) -> None:
        """Begin the plant's trial ``trial``, from its start state if it is in (already validated)."""
        self.learner.begin(trial)
        self._call_began = True
        self.phase = Phase.RUNNING
        self._since = time.monotonic()
        self._early.clear()
        if start is not None:
            self._offer(self.learner.offer_state, start, "state")

    # -- the hot path -----------------------------------------------------------------
    def _on_state(self, raw: bytes) -> None:
        data = self._payload(raw, "state")
        if data is None:
            return
        if self.paused and self.phase is Phase.RUNNING and len(data) >= 2 and data[0] == self.learner.plant_trial \
                and data[1] > self.learner.step:
            self._moved_on = True  # a later step of this trial: the plant did not wait for us
        if self.phase is Phase.RUNNING:
            self._offer(self.learner.offer_state, data, "state")
        elif self.phase is Phase.WAIT_RESET:
            self._early_start(data)

    def _early_start(self, data: np.ndarray) -> None:
        """A state while the reset answer is awaited: validated whole, then kept or begun from."""
        if len(data) < 2 or data[1] != 0:
            self._drop("state", f"state dropped: step {data[1] if len(data) >= 2 else '?'} while a reset is "
                                "awaited (a start state has step 0)")
            return
        why = self.learner.start_problem(data)
        if why is not None:
            self._drop("state", f"state dropped: {why}")
            return
        k = int(data[0])
        if k == self._expected or (self._expected is None and not self._given_up):
            # One reset call is in flight and the plant publishes the start state before it
            # answers: this one is the call's trial. Begin now, a service round trip earlier;
            # the answer is checked against it when it comes, and if it never comes (a reply
            # path still matching: discovery can outlast DISCOVERY_SETTLE_S), the trial goes on.
            # After a call was given up on, its late start state may come first: then the
            # answer says which trial is ours.
            self._begin(k, data.copy())
            return
        if k not in self._early and len(self._early) >= EARLY_STARTS:
            self._early.pop(next(iter(self._early)))
        self._early[k] = data.copy()

    def _payload(self, raw: bytes, what: str) -> np.ndarray | None:
        try:
            return float64_payload(raw)
        except ValueError as exc:
            self._drop(what, f"{what} dropped: {exc}")
            return None

    def _on_reward(self, raw: bytes) -> None:
        if self.phase is Phase.RUNNING:
            data = self._payload(raw, "reward")
            if data is not None:
                self._offer(self.learner.offer_reward, data, "reward")

    def _on_lease(self, raw: bytes) -> None:
        self._lease_at = time.monotonic()

    def _offer(self, offer, data: np.ndarray, what: str) -> None:
        try:
            ready = offer(data)
        except MessageRejected as exc:
            self._drop(what, f"{what} dropped: {exc}")
            return
        note = self.learner.clamp_note
        if note is not None:  # set only when a state was clamped: the hot path reads one attribute
            self.learner.clamp_note = None
            self._warn("clamp", note)
        if ready:
            if self.paused:
                self._held = True
            else:
                self._step()

    def _step(self) -> None:
        if self._test_delay:
            time.sleep(self._test_delay)  # the test hook STEP_DELAY_ENV: a learner slow on purpose
        learner = self.learner
        trial, step = learner.plant_trial, learner.step
        d = learner.decide()
        if d.action is not None:
            self._action.data = [trial, step, d.action]
            self._action_pub.publish(self._action)  # a' goes out before the update
        rec = learner.learn()
        self._since = self._sent_at = time.monotonic()
        if rec is not None:
            self._expected = trial + 1  # a plant counts its trials: the next reset answers this
            self._trial_done(rec)

    def _trial_done(self, rec: TrialRecord) -> None:
        self._publish_trial(rec)
        learner = self.learner
        every = self.config.snapshot_every
        if every and learner.trials_done % every == 0 and not learner.done:
            self._publish_weights(learner.weights())
        if learner.done:
            self._finish_run()
        else:
            self._request_reset()

    # -- watchdog ---------------------------------------------------------------------
    def _tick(self) -> None:
        now = time.monotonic()
        if self.paused:
            return  # an inactive managed learner expects silence (and its manager's lease pauses too)
        if self.phase is not Phase.IDLE and self._lease_lapsed(now):
            return
        if self.phase is Phase.WAIT_PLANT:
            if now >= self._retry_at:
                self._request_reset()
            return
        if self.phase not in (Phase.WAIT_RESET, Phase.RUNNING):
            return
        silent = now - self._since
        learner = self.learner
        if self.phase is Phase.RUNNING and learner.in_trial:
            self._resend(now)
        if silent <= self.config.plant_timeout:
            return
        if not learner.in_trial:
            why = (f"no start state within {silent:.1f} s of the reset call "
                   f"(plant_timeout {self.config.plant_timeout} s)")
            if self._clean:
                # Calling again could make the plant draw a second start state (and answer
                # both): the run would silently leave its seed's streams, so the trial fails.
                self._fail_trial(why)
            else:
                # The run already shows an aborted trial (a plant that went away, say): the
                # retry changes nothing more, and no trial is spent on waiting for the plant.
                self._cancel_reset()
                self.get_logger().warning(f"{why}; asking again")
                self.phase = Phase.WAIT_PLANT
                self._request_reset()
            return
        self._cancel_reset()
        rec = learner.abort()
        self._expected = None
        self.get_logger().warning(
            f"no state from the plant for {silent:.1f} s (plant_timeout {self.config.plant_timeout} s): "
            f"trial {rec.trial} aborted after {rec.steps} steps, no update for the missing transition"
        )
        self._publish_trial(rec)
        if learner.done:
            self._finish_run()
            return
        self.phase = Phase.WAIT_PLANT
        self._request_reset()

    def _resend(self, now: float) -> None:
        """After a silence, publish the last action again (docs/TOPICS.md, "Timeouts and faults")."""
        interval = resend_after(self.config.plant_timeout)
        data = self._action.data
        learner = self.learner
        if (now - self._since < interval or now - self._sent_at < interval or len(data) != 3
                or data[0] != learner.plant_trial or data[1] != learner.step - 1):
            return
        self._action_pub.publish(self._action)
        self._sent_at = now
        self.resends += 1
        self._warn("resend", f"no reply to action {list(data)} for {now - self._since:.2f} s: sent again "
                             f"({self.resends} resends so far)")

    def _lease_lapsed(self, now: float) -> bool:
        timeout = float(self.get_parameter("lease_timeout").value)
        if timeout <= 0 or now - self._lease_at <= timeout:
            return False
        self.get_logger().warning(f"the lease on {self.resolve_topic_name(LEASE_TOPIC)} lapsed (nothing for "
                                  f"{now - self._lease_at:.1f} s, lease_timeout {timeout:g} s): the manager that "
                                  "started this run is gone; the run is stopped")
        self.stop_run()
        return True

    # -- output -----------------------------------------------------------------------
    def _publish_trial(self, rec: TrialRecord) -> None:
        if rec.end == contract.END_ABORTED:
            self._clean = False
        if not self.context.ok():
            return  # after a signal: nothing can be sent any more (weights_out is still saved)
        self.views.trial(self._out.trial(rec, self.learner.obs_dim))
        if rec.end == DIVERGED:
            self.get_logger().warning(
                f"trial {rec.trial}: the TD error or a weight became inf/NaN at step {rec.steps}: that update was not "
                f"applied and run {rec.run} ends here, diverged (alpha = {self.config.agent.alpha} is too large?)")
        elif rec.end != 1 or rec.clamped:
            clamped = f" ({rec.clamped} states clamped into the tile bounds)" if rec.clamped else ""
            self.get_logger().info(f"trial {rec.trial}: {rec.steps} steps, {END_NAMES[rec.end]}{clamped}")

    def _publish_weights(self, w: np.ndarray) -> None:
        if not self.context.ok():
            return
        self._out.weights(self.config.run, self.learner.trials_done, w)
        self.views.weights(w, self.config.agent, self.config.task.name)

    def flush(self, timeout_s: float = FLUSH_TIMEOUT_S) -> None:
        """Wait until subscribers acknowledged the per-trial messages and the actions (before exiting).

        The actions too: a recorder that is behind gets the last ones only from a publisher
        that still exists.  At most ``timeout_s`` in all (a subscriber that died never acknowledges).
        """
        if self.context.ok():
            self._out.flush([self._action_pub], timeout_s)

    def _drop(self, what: str, text: str) -> None:
        self.dropped[what] = self.dropped.get(what, 0) + 1
        self._warn(what, text)

    def _warn(self, key: str, text: str) -> None:
        # At most one line per second per kind: a flood of bad messages must not flood the log.
        now = time.monotonic()
        if now - self._warned.get(key, -math.inf) >= 1.0:
            self._warned[key] = now
            self.get_logger().warning(text)


def finish(node: LearnerNode) -> None:
    """The learner's last words on a signal (step 2 of :func:`sutton_rl.ros.main.run_node`).

    A run in progress is stopped as ``stop_run`` would (the trial in progress is reported
    as aborted, the weights published and ``weights_out`` saved); then the trial messages and
    the actions are given up to ``FLUSH_TIMEOUT_S`` to be acknowledged, so a recorder gets the
    last trial and its steps.
    """
    if node.phase is not Phase.IDLE and node.learner is not None:
        node.stop_run()
    node.flush()


#: The exit status of a learner with ``exit_on_done`` whose run was refused (another learner
#: serves ``start_run`` in its namespace; :mod:`sutton_rl.ros.main` lists every status).
EXIT_REFUSED = 4


def exit_status(node: LearnerNode) -> int:
    """The status of a learner that ended by itself (``exit_on_done``): 0, or :data:`EXIT_REFUSED`."""
    return EXIT_REFUSED if node.refused_runs and not node.runs_done else 0


def main(argv: list[str] | None = None) -> int:
    """``sutton-rl learner`` / ``ros2 run sutton_rl learner``: run until a signal (or the run's end)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    refused = check_command_line(PROG, argv, lambda: help_text(PROG))
    if refused is not None:
        return refused
    from rclpy.experimental import EventsExecutor

    from sutton_rl.ros.main import run_node

    node_cls = LearnerNode
    if given_flag(argv, "managed", command_line_fqn(argv, "learner")):
        from sutton_rl.ros.learner_lifecycle import ManagedLearnerNode

        node_cls = ManagedLearnerNode
    return run_node(PROG, argv, lambda ctx: node_cls(context=ctx), EventsExecutor,
                    done=lambda node: node.finished, status=exit_status, finish=finish,
                    errors=(ConfigError, OSError, ValueError),
                    teardown_timeout=TEARDOWN_TIMEOUT_S)


if __name__ == "__main__":
    sys.exit(main())
