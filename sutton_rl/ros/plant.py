"""ROS 2 plant node: serves any plant of :data:`sutton_rl_env.registry.PLANTS` on the topic contract.

Run it with ``sutton-rl plant --ros-args -p task:=acrobot ...`` or
``ros2 run sutton_rl plant --ros-args ...``. The topics and services are exactly those of
docs/TOPICS.md (relative names, so ``-r __ns:=/pair1`` moves the pair):

* publishes ``reward`` ``[trial, step, r]`` **then** ``state``
  ``[trial, step, status, applied_action, x...]`` (``std_msgs/Float64MultiArray``);
* subscribes ``action`` ``[trial, step, a]`` (``std_msgs/Int64MultiArray``);
* serves ``reset`` (``std_srvs/Trigger``): draws a start state, counts the trial
  (``0, 1, ...`` since the node started), publishes the step-0 state and answers
  ``message="trial=<k>"``.

Parameters (all declared with descriptions and ranges; ``read-only`` ones cannot change
after start-up, the others are validated and applied at the next step):

==================  =========  ==============  ============================================
name                type       default         meaning
==================  =========  ==============  ============================================
``config_file``     string     ''              task YAML giving the defaults of task, seed, plant.* (read-only)
``variant``         string     ''              variant of config_file, e.g. figure6 (read-only)
``task``            string     mountain_car    the plant (read-only)
``seed``            int >= 0   0               run seed: start/noise streams (setting it restarts them)
``mode``            string     lockstep        ``lockstep`` or ``realtime`` (read-only)
``rate_hz``         double     5.0             real-time step rate (read-only)
``action_timeout``  double     0.5             real-time: s without an action -> safe action
``safe_action``     int        -1              real-time fallback; -1 = the task's zero action
``max_steps``       int >= 0   0               plant-side step limit (status 2); 0 = none
``clock_dt``        double     0.0             lock-step: simulated s per step on ``clock``; 0 = none (read-only)
``plant.<field>``   per field  config default  dynamics override, e.g. ``plant.gravity``
==================  =========  ==============  ============================================

``config_file`` is the learner's: an absolute path, else a path from the working directory,
else a bare name (``mountain_car.yaml`` or ``config/mountain_car.yaml``) in the installed
``share/sutton_rl/config`` (:func:`sutton_rl.experiment.resolve_config`).  It gives the
defaults of ``task``, ``seed`` (the file's root seed, as the learner takes it) and the
``plant.<field>`` dynamics overrides; parameters given explicitly win.  The file's
``max_steps`` stays the learner's (it truncates the trial; the plant's ``max_steps`` is an
extra plant-side limit, 0 unless set).

With ``-p gymnasium_id:=ID`` the node serves any Gymnasium environment instead of one of
ours (:mod:`sutton_rl.ros.gym_plant`: same topics, modes and run parameters).

Determinism: the plant owns the streams ``sutton_rl.core.rng.stream_states(seed)`` and calls the
same compiled ``plant_reset``/``plant_step`` as the batched runner, so trial ``k`` starts
from the ``k``-th draw of the start stream, and the trajectories of plant node + learner
with seed ``S`` are bit-identical to the runner's run with seed ``S``.

The node only moves messages: :class:`sutton_rl.plant.PlantCore` (no ROS) holds the trial logic and
writes straight into the buffers that the reused outgoing messages carry, so a lock-step
round trip allocates no message and logs nothing.
"""

from __future__ import annotations

import math
import sys
import time
from array import array
from dataclasses import fields, replace
from types import SimpleNamespace
from typing import Any

from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    SetParametersResult,
)
from rclpy.exceptions import ParameterException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.service import Service
from rosgraph_msgs.msg import Clock as RosClock
from std_msgs.msg import Float64MultiArray, Int64MultiArray
from std_srvs.srv import Trigger

from sutton_rl import contract
from sutton_rl.contract import STEP_READER_DEPTH, action_triple
from sutton_rl.experiment import ExperimentConfig, load_experiment, resolve_config
from sutton_rl.plant import (
    ACTION_TIMEOUT_RANGE,
    CLOCK_DT_RANGE,
    DROP_LOG_PERIOD_S,
    DROP_REASONS,
    MAX_STEPS_LIMIT,
    MODES,
    RATE_HZ_RANGE,
    RUNTIME_PARAMETERS,
    SEED_LIMIT,
    ZERO_ACTIONS,
    PlantCore,
    PlantNodeConfig,
    TrialCore,
    check_choice,
)
from sutton_rl.ros.main import FLUSH_TIMEOUT_S, TEARDOWN_TIMEOUT_S, run_node, spin_slice
from sutton_rl.ros.params import check_command_line, declare
from sutton_rl.ros.qos import STEP_QOS, profile
from sutton_rl_env.registry import PLANTS

PROG = "sutton-rl plant"

QOS = STEP_QOS  # the contract's per-step QoS (sutton_rl/qos.py)
#: The action reader: the contract's profile with a queue sized to a flood (matching is unchanged).
ACTION_READER_QOS = profile(replace(contract.STEP_QOS, depth=STEP_READER_DEPTH))


class PlantNode(Node):
    """The plant as a ROS 2 node (see the module docstring for topics and parameters).

    Construct it like any node (``context=``, ``namespace=``, ``parameter_overrides=``
    are passed on); a bad parameter raises ``ValueError`` (or rclpy's
    ``ParameterException`` for a wrong type or a value outside a declared range), and the
    half-built node is destroyed first.
    """

    def __init__(self, node_name: str = "plant", **kwargs: Any) -> None:
        """Declare the parameters, build the plant and create the topics and services."""
        super().__init__(node_name, **kwargs)
        try:
            self._setup()
        except BaseException:
            self.destroy_node()
            raise

    def _setup(self) -> None:
        self._config = self._declare_parameters()
        # The outgoing messages are built once; the core writes into their data arrays
        # (handed over, not assigned: the setter copies unless field checks are on).
        self._state_msg = Float64MultiArray()
        self._reward_msg = Float64MultiArray()
        self._core = self._make_core(self._state_msg.data, self._reward_msg.data)
        self._dropped: dict[str, int] = {}
        self._republished = 0
        self._last_warned: dict[str, float] = {}
        self._pub_reward = self.create_publisher(Float64MultiArray, "reward", QOS)
        self._pub_state = self.create_publisher(Float64MultiArray, "state", QOS)
        realtime = self._config.mode == "realtime"
        self._timer = None
        if realtime:
            self._timer = self.create_timer(1.0 / self._config.rate_hz, self._on_tick)
        on_action = self._on_action_realtime if realtime else self._on_action_lockstep
        # Raw bytes, filtered before any message object is built, and a reader queue sized to
        # a flood: stale or malformed actions cannot push the learner's out (docs/TOPICS.md).
        self._sub_action = self.create_subscription(Int64MultiArray, "action", on_action,
                                                    ACTION_READER_QOS, raw=True)
        self._srv_reset = self._serve_reset()
        # A plant of another config (the topic adapter's) makes no clock: it follows its robot's.
        clock_dt = getattr(self._config, "clock_dt", 0.0)
        self._sim_clock = SimClock(self, clock_dt) if clock_dt > 0 else None
        self.add_on_set_parameters_callback(self._validate_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)
        c = self._config
        timing = f"realtime at {c.rate_hz:g} Hz, action_timeout {c.action_timeout:g} s, " if realtime else "lockstep, "
        if self._sim_clock is not None:
            timing += f"{clock_dt:g} s a step on {self.resolve_topic_name('clock')}, "
        self.get_logger().info(
            f"plant {self._describe()} ({timing}seed {c.seed}, safe_action {c.safe_action}, "
            f"max_steps {c.max_steps or 'none'}) {self._serving()}"
        )

    def _serve_reset(self) -> Service | None:
        """The contract's ``reset`` service (the adapter's waits for its robot: None until then)."""
        return self.create_service(Trigger, "reset", self._on_reset)

    def _serving(self) -> str:
        return f"serving {self.resolve_topic_name('reset')}"

    def _make_core(self, state_buf: array, reward_buf: array) -> TrialCore:
        """The trial logic this node serves, writing into the outgoing messages' buffers."""
        return PlantCore(self._config, state_buf, reward_buf)

    def _describe(self) -> str:
        """What the start-up line calls the plant."""
        return f"{self._config.task} (overrides {dict(self._config.plant) or 'none'})"

    # -- parameters -------------------------------------------------------------------

    def _declare_parameters(self) -> PlantNodeConfig:
        # The field defaults, not a built config: that would have resolved safe_action.
        defaults = SimpleNamespace(**{f.name: f.default for f in fields(PlantNodeConfig)})
        from_file = self._config_file_defaults()
        if from_file is not None:
            defaults.task, defaults.seed, file_plant = from_file.task.name, from_file.seed, dict(from_file.task.plant)
        else:
            file_plant = {}
        task = declare(
            self,
            "task",
            defaults.task,
            ParameterDescriptor(
                description="the plant to simulate",
                additional_constraints=f"one of {', '.join(sorted(PLANTS))}",
                read_only=True,
            ),
        )
        check_choice(PlantNodeConfig.__name__, "task", task, sorted(PLANTS))
        spec = PLANTS[task]
        run = self._declare_run_parameters(defaults, spec.n_actions, ZERO_ACTIONS.get(task),
                                           "sutton_rl.core.rng.stream_states(seed)")
        # The file's overrides count only for the file's task (an explicit task:= of another
        # plant starts from that plant's defaults).
        overrides: dict[str, Any] = dict(file_plant) if from_file is not None and task == defaults.task else {}
        for f in fields(spec.config_cls):
            default = f.default
            # Only scalar fields (numbers, strings) are parameters; e.g. puddle world's
            # puddle segments keep their defaults (or the config file's).
            if isinstance(default, bool) or not isinstance(default, (int, float, str)):
                continue
            value = declare(
                self,
                f"plant.{f.name}",
                overrides.get(f.name, default),
                ParameterDescriptor(
                    description=f"dynamics override: {spec.config_cls.__name__}.{f.name} (default {default!r})",
                    read_only=True,
                ),
            )
            if value != default:
                overrides[f.name] = value
            else:
                overrides.pop(f.name, None)
        return PlantNodeConfig(task=task, plant=overrides, **run)

    def _declare_run_parameters(self, defaults: Any, n_actions: int, zero: int | None, streams: str) -> dict[str, Any]:
        """Declare the run and timing parameters every plant the node serves has; their values by name.

        ``defaults`` has the default of each; ``zero`` is the plant's zero action (``None``:
        it has none); ``streams`` says where the seed's random numbers go.
        """

        def integer(name: str, default: int, low: int, high: int, description: str, read_only: bool) -> int:
            rng = IntegerRange(from_value=low, to_value=high, step=1)
            desc = ParameterDescriptor(description=description, integer_range=[rng], read_only=read_only)
            return declare(self, name, default, desc)

        def real(name: str, default: float, bounds: tuple[float, float], description: str, read_only: bool) -> float:
            rng = FloatingPointRange(from_value=bounds[0], to_value=bounds[1], step=0.0)
            desc = ParameterDescriptor(description=description, floating_point_range=[rng], read_only=read_only)
            return declare(self, name, default, desc)

        seed = integer("seed", defaults.seed, 0, SEED_LIMIT,
                       f"run seed: the plant's random numbers come from {streams}; "
                       "setting it restarts the streams and the trial count (a trial in progress ends)",
                       False)
        mode = declare(
            self,
            "mode",
            defaults.mode,
            ParameterDescriptor(
                description="lockstep: step when the action for the current step arrives; "
                "realtime: step at rate_hz with the latest action",
                additional_constraints=f"one of {', '.join(MODES)}",
                read_only=True,
            ),
        )
        rate_hz = real("rate_hz", defaults.rate_hz, RATE_HZ_RANGE, "real-time mode: steps per second", True)
        action_timeout = real("action_timeout", defaults.action_timeout, ACTION_TIMEOUT_RANGE,
                              "real-time mode: seconds without an action after which safe_action is applied",
                              False)
        safe_action = integer(
            "safe_action", defaults.safe_action, -1, n_actions - 1,
            "real-time mode: the action applied when no action arrived within action_timeout; -1 = the "
            + (f"task's zero action ({zero})" if zero is not None
               else "task's zero action (this task has none: set it)"),
            False,
        )
        max_steps = integer("max_steps", defaults.max_steps, 0, MAX_STEPS_LIMIT,
                            "the plant ends a trial after this many steps with status 2 (truncated); 0 = no limit",
                            False)
        clock_dt = real("clock_dt", defaults.clock_dt, CLOCK_DT_RANGE,
                        "lock-step mode: simulated seconds per step, published as rosgraph_msgs/Clock on 'clock' "
                        "(the pair's nodes take it with use_sim_time:=true -r /clock:=clock); 0 = no clock", True)
        return {"seed": seed, "mode": mode, "rate_hz": rate_hz, "action_timeout": action_timeout,
                "safe_action": safe_action, "max_steps": max_steps, "clock_dt": clock_dt}

    def _config_file_defaults(self) -> ExperimentConfig | None:
        """The experiment of the ``config_file`` parameter (resolved), or None when it is empty."""
        cfile = declare(self, "config_file", "", ParameterDescriptor(
            description="task YAML giving the defaults of task, seed and plant.*: a path, or a bare name such "
                        "as mountain_car.yaml found in the installed share/sutton_rl/config", read_only=True))
        variant = declare(self, "variant", "", ParameterDescriptor(
            description="variant of config_file (e.g. figure6)", read_only=True))
        if not cfile:
            if variant:
                raise ValueError(f"variant = {variant!r} is not allowed without config_file; allowed: ''")
            return None
        return load_experiment(resolve_config(cfile), variant or None)  # ConfigError (a ValueError): one line

    @staticmethod
    def _runtime_changes(params: list[Parameter]) -> dict[str, Any]:
        return {p.name: p.value for p in params if p.name in RUNTIME_PARAMETERS}

    def _validate_parameters(self, params: list[Parameter]) -> SetParametersResult:
        # rclpy has already refused read-only parameters, wrong types and values outside
        # the declared ranges; what is left are the cross-field rules of the config.
        changes = self._runtime_changes(params)
        if changes:
            try:
                replace(self._config, **changes)
            except ValueError as exc:
                return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    def _apply_parameters(self, params: list[Parameter]) -> None:
        changes = self._runtime_changes(params)
        if changes:
            # Setting the seed restarts the streams even to the same value: a sweep's next run
            # (or a Gymnasium ``reset(seed=S)``) with seed S must start where a fresh plant would.
            reseed = "seed" in changes
            self._config = replace(self._config, **changes)
            self._core.reconfigure(self._config)
            if reseed:
                self._core.reseed(self._config.seed)
            self.get_logger().info(f"parameters changed: {changes}" + (" (streams restarted)" if reseed else ""))

    @property
    def config(self) -> PlantNodeConfig:
        """The node's current configuration."""
        return self._config

    @property
    def core(self) -> TrialCore:
        """The plant's trial logic and state (read it, do not drive it from outside)."""
        return self._core

    def flush(self, timeout_s: float = FLUSH_TIMEOUT_S) -> None:
        """Before exiting: wait (at most ``timeout_s`` in all) until every subscriber acknowledged the
        per-step messages, so a recorder that is behind still gets the last ones (a publisher that
        is gone cannot resend what a subscriber missed)."""
        from rclpy.duration import Duration

        if not self.context.ok():
            return
        end = time.monotonic() + timeout_s
        for pub in (self._pub_reward, self._pub_state):
            pub.wait_for_all_acked(Duration(seconds=max(0.0, end - time.monotonic())))

    @property
    def dropped(self) -> dict[str, int]:
        """How many actions were dropped so far, per reason key of :data:`DROP_REASONS`."""
        return dict(self._dropped)

    @property
    def republished(self) -> int:
        """How many times a step's reply was published again for a duplicate action (lock-step)."""
        return self._republished

    # -- callbacks --------------------------------------------------------------------

    def _drop(self, reason: str, data: Any) -> None:
        n = self._dropped[reason] = self._dropped.get(reason, 0) + 1
        now = time.monotonic()
        if now - self._last_warned.get(reason, -math.inf) >= DROP_LOG_PERIOD_S:
            self._last_warned[reason] = now
            core = self._core
            self.get_logger().warning(
                f"dropped action {_shown(data)}: {DROP_REASONS[reason]} (plant at trial {core.trial}, "
                f"step {core.step}, {'running' if core.running else 'not running'}); "
                f"{n} dropped for this reason so far"
            )

    def _on_reset(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        k = self._core.reset()
        if self._timer is not None:
            # The first real-time step comes one full period after the start state.
            self._timer.reset()
        if self._sim_clock is not None:
            self._sim_clock.publish()  # the start state is stamped at the time the last trial ended
        self._pub_state.publish(self._state_msg)
        response.success = True
        response.message = f"trial={k}"
        return response

    def _action_of(self, raw: bytes) -> tuple[int, int, int] | None:
        """``(trial, step, a)`` of a serialized action; None (counted as malformed) otherwise."""
        try:
            data = action_triple(raw)
        except ValueError:
            data = None
        if data is None:
            self._drop("malformed", raw)
        return data

    def _on_action_lockstep(self, raw: bytes) -> None:
        data = self._action_of(raw)
        if data is None:
            return
        core = self._core
        trial, step, action = data
        reason = core.accept_lockstep(trial, step, action)
        if reason is not None:
            if reason == "duplicate":
                self._duplicate(data)
            else:
                self._drop(reason, data)
            return
        core.advance(action)
        if self._sim_clock is not None:
            self._sim_clock.advance()  # the step's time goes out before its reply, so a sim-time reader stamps it so
        # Reward first, then state (docs/TOPICS.md, "One step, in order").
        self._pub_reward.publish(self._reward_msg)
        self._pub_state.publish(self._state_msg)

    def _duplicate(self, data: tuple[int, int, int]) -> None:
        # A learner's resend: its action or our reply was lost. The reply is published again
        # (unchanged: the buffers hold it until the next step); the plant does not step.
        self._dropped["duplicate"] = self._dropped.get("duplicate", 0) + 1
        if self._core.republish_due(time.monotonic()):
            self._republished += 1
            self._pub_reward.publish(self._reward_msg)
            self._pub_state.publish(self._state_msg)

    def _on_action_realtime(self, raw: bytes) -> None:
        data = self._action_of(raw)
        if data is None:
            return
        reason = self._core.accept_realtime(data[0], data[1], data[2], time.monotonic())
        if reason == "duplicate":
            self._dropped["duplicate"] = self._dropped.get("duplicate", 0) + 1
        elif reason is not None:
            self._drop(reason, data)

    def _on_tick(self) -> None:
        core = self._core
        if not core.running:
            return
        core.advance(core.realtime_action(time.monotonic()))
        self._pub_reward.publish(self._reward_msg)
        self._pub_state.publish(self._state_msg)


#: Steps simulated so far per clock topic, in this process: a plant host's rebuilt plant goes on
#: from its predecessor's time, so a pair's clock never runs backward across runs and rebuilds.
_SIM_STEPS: dict[str, int] = {}
#: ``/clock`` readers (rclpy's TimeSource) are best effort, depth 1; a reliable writer matches them.
CLOCK_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE)


class SimClock:
    """A lock-step plant's simulated time on ``clock``: ``clock_dt`` seconds per step (integer nanoseconds)."""

    def __init__(self, node: Node, clock_dt: float) -> None:
        self._pub = node.create_publisher(RosClock, "clock", CLOCK_QOS)
        self._key = self._pub.topic_name
        self._dt_ns = max(1, round(clock_dt * 1e9))
        self._msg = RosClock()
        _SIM_STEPS.setdefault(self._key, 0)

    @property
    def steps(self) -> int:
        """Steps simulated on this clock topic in this process so far."""
        return _SIM_STEPS[self._key]

    def advance(self) -> None:
        """One more step: publish the time after it."""
        _SIM_STEPS[self._key] += 1
        self.publish()

    def publish(self) -> None:
        """Publish the current simulated time."""
        ns = _SIM_STEPS[self._key] * self._dt_ns
        self._msg.clock.sec, self._msg.clock.nanosec = divmod(ns, 1_000_000_000)
        self._pub.publish(self._msg)


def _shown(data: Any) -> str:
    """An action for the log: its numbers (a serialized one decoded), at most 8 of them."""
    if isinstance(data, (bytes, bytearray, memoryview)):
        try:
            data = contract.multiarray_data(bytes(data), "i8")
        except ValueError:
            return f"<{len(data)} bytes that are no Int64MultiArray>"
    values = [int(v) for v in list(data)[:8]]
    return str(values)[:-1] + (", ...]" if len(data) > 8 else "]")


def _usage() -> str:
    rows = "\n".join(
        f"  -p {name}:=..." for name in ("config_file", "variant", "task", "seed", "mode", "rate_hz", "action_timeout",
                                        "safe_action", "max_steps", "clock_dt", "plant.<field>")
    )
    return (
        f"usage: {PROG} [--ros-args -p NAME:=VALUE ...]\n\n"
        "A ROS 2 plant on the sutton_rl topic contract (docs/TOPICS.md).\n"
        f"parameters:\n{rows}\n"
        "(see 'ros2 param describe' or the module docstring of sutton_rl.ros.plant)\n\n"
        "With -p gymnasium_id:=ID the plant is any Gymnasium environment instead\n"
        "(sutton-rl plant --help --ros-args -p gymnasium_id:=CartPole-v1 lists its parameters)."
    )


def main(argv: list[str] | None = None) -> int:
    """Run the plant node until SIGINT/SIGTERM; return the exit status.

    ``argv`` is the argument list without the program name (``--ros-args ...``
    included); ``None`` means ``sys.argv[1:]``. 0 after a signal, 2 for bad arguments
    or parameters (the reason is printed on stderr in one line).
    """
    args = list(sys.argv[1:] if argv is None else argv)
    from sutton_rl.ros import gym_plant  # here, not at the top: it imports this module

    if gym_plant.wants_gymnasium(args):  # -p gymnasium_id:=... : any Gymnasium environment as the plant
        return gym_plant.main(args)
    refused = check_command_line(PROG, args, _usage)
    if refused is not None:
        return refused
    from rclpy.experimental import EventsExecutor

    return run_node(PROG, args, lambda ctx: PlantNode(context=ctx), EventsExecutor, spin=spin_slice,
                    finish=lambda node: node.flush(), errors=(ValueError, ParameterException),
                    teardown_timeout=TEARDOWN_TIMEOUT_S)


if __name__ == "__main__":
    sys.exit(main())
