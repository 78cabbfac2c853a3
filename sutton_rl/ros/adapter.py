"""ROS 2 topic adapter: a robot's or simulator's own topics served as a contract plant.

``sutton-rl adapter --ros-args -p config_file:=robot.yaml`` (``ros2 run sutton_rl adapter``).
The file (:mod:`sutton_rl.adapter_config`, docs/ROBOTS.md) names the robot's topics and
types, the fields that make the observation, the command message of each discrete action,
the reward and the end of a trial, and the robot's reset service. Message types are found
with ``importlib`` (``sensor_msgs/msg/JointState`` -> ``sensor_msgs.msg.JointState``) and
their own field introspection; a type of your own needs its package built and sourced.

The contract side is our plant node's (:class:`sutton_rl.ros.plant.PlantNode`, with the trial
core :class:`sutton_rl.adapter.AdapterCore`): the same ``state``/``reward``/``action``/``reset``,
keys, drop rules and republish of a duplicate, so ``sutton-rl check-plant`` passes it. What
differs is where a step's observation comes from:

* ``mode: realtime`` (a robot): a timer at ``rate_hz`` on the node's ROS clock (a simulator's
  ``/clock`` with ``-p use_sim_time:=true``) steps with the latest message of every observed
  topic; one older than its ``max_age`` (ROS clock) holds the step until a fresh one arrives.
  A learner's action is commanded when it arrives; at each tick the latest action is
  commanded again, or ``safe_action`` once none came for ``action_timeout`` (ROS clock).
* ``mode: lockstep`` (a stepped simulator, which advances one step per command): the
  learner's action for the current step is commanded at once, and the step completes with
  the first message of every observed topic that arrives after the command.

``reset`` is served once the robot is found (its topics and reset service matched on the
graph), so a learner waits for a robot started late. It is answered at once with the next
trial index; the step-0 state follows when the robot's reset service (if any) has answered
and every observed topic has spoken since (in lock-step mode since the request: a stepped
simulator publishes its reset state before it answers). A topic silent for ``plant_timeout``
s (wall clock) while the adapter waits on it (in real-time mode: at any time during a trial)
aborts the trial with one line naming the topic: nothing more is published for it, so the
learner reports it aborted and resets.
A user's reward function that raises aborts the trial with its message; the node lives.
"""

from __future__ import annotations

import importlib
import math
import sys
import time
from array import array
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from rcl_interfaces.msg import ParameterDescriptor
from rclpy.clock import Clock, ClockType
from rclpy.exceptions import ParameterException
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.service import Service
from std_srvs.srv import Trigger

from sutton_rl.adapter import AdapterCore, RewardFunctionError, read_field, write_field
from sutton_rl.adapter_config import AdapterConfig, load_adapter_config
from sutton_rl.core.config import ConfigError
from sutton_rl.experiment import resolve_config
from sutton_rl.plant import TrialCore
from sutton_rl.ros.main import TEARDOWN_TIMEOUT_S, run_node, spin_slice
from sutton_rl.ros.params import check_command_line, declare
from sutton_rl.ros.plant import PlantNode

PROG = "sutton-rl adapter"
#: How often the wall-clock watchdog looks for a silent topic or an unanswered robot reset.
WATCH_PERIOD_S = 0.05
#: The robot's reset service is called only once it has been on the graph this long: a
#: service seen a moment ago may not yet have matched the reader of its answer (DDS discovery),
#: and an answer lost so would cost the trial.
ROBOT_SETTLE_S = 0.5
#: At most one warning per topic in this many seconds for a message the paths cannot read.
WARN_PERIOD_S = 2.0
#: While the robot is not found, what is missing is logged at most once in this many seconds.
ROBOT_WAIT_LOG_S = 5.0


def interface_class(type_name: str) -> Any:
    """The Python class of ``pkg/msg/Name`` or ``pkg/srv/Name``, or None when it is not installed."""
    pkg, kind, name = type_name.split("/")
    try:
        module = importlib.import_module(f"{pkg}.{kind}")
    except ImportError:
        return None
    return getattr(module, name, None)


def fields_of(type_name: str) -> Mapping[str, str] | None:
    """The fields of an installed message type (a service type: of its request), or None."""
    cls = interface_class(type_name)
    if cls is not None and type_name.split("/")[1] == "srv":
        cls = getattr(cls, "Request", None)
    getter = getattr(cls, "get_fields_and_field_types", None)
    return dict(getter()) if callable(getter) else None


@dataclass
class _Pending:
    """What the adapter waits on the robot for: a trial's start (``action`` -1) or a step's reply."""

    trial: int
    action: int
    since: float  # monotonic time the wait began
    marks: dict[str, int] | None  # message counts to exceed; None: the robot's reset has not answered
    step: int = -1
    called: bool = False  # the robot's reset service has been called for it


class AdapterNode(PlantNode):
    """The topic adapter as a ROS 2 node (see the module docstring); a bad file raises ConfigError (one line)."""

    def __init__(self, node_name: str = "adapter", **kwargs: Any) -> None:
        """Read the adapter file, create the contract side (the plant node's) and the robot side."""
        super().__init__(node_name, **kwargs)

    # -- the plant node's hooks -------------------------------------------------------

    def _declare_parameters(self) -> AdapterConfig:
        path = declare(self, "config_file", "", ParameterDescriptor(
            description="the adapter's YAML file (docs/ROBOTS.md): a path, or a bare name found in the installed "
                        "share/sutton_rl/config", read_only=True))
        if not path:
            raise ConfigError("config_file = '' is invalid: the adapter's YAML file, e.g. "
                              "-p config_file:=standin_mountain_car_adapter.yaml (docs/ROBOTS.md)")
        return load_adapter_config(resolve_config(path), fields_of)

    def _make_core(self, state_buf: array, reward_buf: array) -> TrialCore:
        return AdapterCore(self._config, state_buf, reward_buf)

    def _serve_reset(self) -> Service | None:
        """None: ``reset`` is served once the robot is on the graph (:meth:`_look_for_robot`).

        Until then a learner or check-plant finds no plant and waits, rather than calling a
        reset the adapter cannot pass on: the robot may be started after the adapter, or be
        seconds from being discovered.
        """
        return None

    def _serving(self) -> str:
        return f"serving {self.resolve_topic_name('reset')} once the robot is found"

    def _look_for_robot(self, now: float) -> None:
        """Serve ``reset`` once every robot topic and the reset service are matched; until then say what is not."""
        missing = [f"no publisher of {sub.topic_name}" for sub in self._robot_subs if sub.get_publisher_count() == 0]
        missing += [f"no subscriber of {pub.topic_name}" for pub in self._robot_pubs.values()
                    if pub.get_subscription_count() == 0]
        if self._reset_client is not None and not self._reset_client.service_is_ready():
            missing.append(f"no {self.resolve_service_name(self._reset_client.srv_name)} service")
        if not missing:
            self._srv_reset = super()._serve_reset()
            self.get_logger().info(f"robot found: serving {self.resolve_topic_name('reset')}")
        elif now - self._waiting_logged >= ROBOT_WAIT_LOG_S:
            self._waiting_logged = now
            self.get_logger().info(f"waiting for the robot ({', '.join(missing)}; a QoS that does not match "
                                   f"counts as none: docs/ROBOTS.md)")

    def _describe(self) -> str:
        c = self._config
        reset = f"reset by {c.reset.service} ({c.reset.type})" if c.reset else "no reset service"
        return (f"adapter of {c.source} ({c.obs_dim} observations from "
                f"{', '.join(c.topics[a].name for a in c.observed_topics)}; {c.n_actions} actions on "
                f"{', '.join(c.topics[a].name for a in c.command_topics)}; {reset}; "
                f"plant_timeout {c.plant_timeout:g} s)")

    def _setup(self) -> None:
        super()._setup()
        c: AdapterConfig = self._config
        self._latest: dict[str, Any] = {}
        self._count = {a: 0 for a in c.observed_topics}
        self._stamp = {a: -math.inf for a in c.observed_topics}  # ROS clock at arrival (s)
        self._heard = {a: time.monotonic() for a in c.observed_topics}  # wall clock at arrival
        self._warned: dict[str, float] = {}
        self._pending: _Pending | None = None
        self._tick_due = False
        self._aborted = 0
        self._classes = {a: interface_class(s.type) for a, s in c.topics.items()}
        self._robot_subs = []
        for alias in c.observed_topics:
            spec = c.topics[alias]
            self._robot_subs.append(self.create_subscription(
                self._classes[alias], spec.name, lambda msg, a=alias: self._on_robot(a, msg), _qos(spec.reliability)))
        self._robot_pubs = {a: self.create_publisher(self._classes[a], c.topics[a].name, _qos(c.topics[a].reliability))
                            for a in c.command_topics}
        self._reset_client = None
        if c.reset is not None:
            self._reset_srv_type = interface_class(c.reset.type)
            self._reset_client = self.create_client(self._reset_srv_type, c.reset.service)
        self._reset_ready_since = math.inf
        self._waiting_logged = -math.inf
        self._watch = self.create_timer(WATCH_PERIOD_S, self._on_watch, clock=Clock(clock_type=ClockType.STEADY_TIME))

    # -- robot side -------------------------------------------------------------------

    def _now(self) -> float:
        """The ROS clock in seconds (a simulator's /clock with use_sim_time)."""
        return self.get_clock().now().nanoseconds * 1e-9

    def _warn(self, key: str, text: str) -> None:
        now = time.monotonic()
        if now - self._warned.get(key, -math.inf) >= WARN_PERIOD_S:
            self._warned[key] = now
            self.get_logger().warning(text)

    def _on_robot(self, alias: str, msg: Any) -> None:
        self._latest[alias] = msg
        self._count[alias] += 1
        self._stamp[alias] = self._now()
        self._heard[alias] = time.monotonic()
        if self._pending is not None and self._pending.marks is not None:
            self._complete_pending()
        elif self._tick_due:
            self._tick()

    def _observation(self) -> list[float] | None:
        """The observation from the latest messages, or None (logged) when a path cannot be read."""
        values = []
        for path in self._config.observation:
            msg = self._latest.get(path.topic)
            if msg is None:
                return None
            try:
                v = read_field(msg, path)
            except (IndexError, AttributeError, TypeError, ValueError) as exc:
                self._warn(path.topic, f"cannot read {path.text} from the latest message "
                           f"({type(exc).__name__}: {exc}); waiting for one that has it")
                return None
            if not math.isfinite(v):
                self._warn(path.topic, f"{path.text} = {v}: not finite; waiting for a finite one")
                return None
            values.append(v)
        return values

    def _command(self, action: int) -> None:
        """Publish the command messages of ``action`` (one per command topic)."""
        for alias, pub in self._robot_pubs.items():
            msg = self._classes[alias]()
            for path, values in self._config.action:
                if path.topic == alias:
                    write_field(msg, path, values[action])
            pub.publish(msg)

    def _abort(self, line: str) -> None:
        """End the trial in progress (or the one starting) with one line; the learner times out and resets."""
        self._aborted += 1
        self._pending = None
        self._tick_due = False
        self._core.abort()
        self.get_logger().error(line)
        if self._config.mode == "realtime":
            self._command(self._config.safe_action)

    def _step(self, action: int, values: list[float]) -> None:
        core: AdapterCore = self._core
        core.observe(values)
        try:
            core.advance(action)
        except RewardFunctionError as exc:
            self._abort(f"trial {core.trial} aborted at step {core.step}: {exc}")
            return
        self._pub_reward.publish(self._reward_msg)
        self._pub_state.publish(self._state_msg)
        if not core.running and self._config.mode == "realtime":
            self._command(self._config.safe_action)

    def _complete_pending(self) -> None:
        p = self._pending
        if p is None or p.marks is None or any(self._count[a] <= m for a, m in p.marks.items()):
            return
        values = self._observation()
        if values is None:
            return
        self._pending = None
        core: AdapterCore = self._core
        if p.action < 0:
            core.observe(values)
            core.trial = p.trial - 1  # reset() counts it: the index the reset answered
            core.reset()
            if self._timer is not None:
                self._timer.reset()  # the first real-time step one full period after the start state
            self._pub_state.publish(self._state_msg)
        else:
            self._step(p.action, values)

    def _call_robot_reset(self) -> None:
        """Call the robot's reset service for the pending start once the service has settled on the graph."""
        p = self._pending
        client = self._reset_client
        if p is None or p.called or client is None:
            return
        now = time.monotonic()
        if not client.service_is_ready():
            self._reset_ready_since = math.inf
            return
        self._reset_ready_since = min(self._reset_ready_since, now)
        if now - self._reset_ready_since < ROBOT_SETTLE_S:
            return
        p.called = True
        future = client.call_async(self._reset_srv_type.Request())
        future.add_done_callback(lambda f, k=p.trial, m=dict(self._count): self._on_robot_reset(k, m, f))

    def _on_watch(self) -> None:
        now = time.monotonic()
        c: AdapterConfig = self._config
        p = self._pending
        if self._reset_client is not None:
            ready = self._reset_client.service_is_ready()
            self._reset_ready_since = min(self._reset_ready_since, now) if ready else math.inf
        if self._srv_reset is None:
            self._look_for_robot(now)
            return
        if p is not None:
            if p.marks is None:
                self._call_robot_reset()
                if now - p.since > c.plant_timeout:
                    state = "did not answer" if p.called else "was not available"
                    name = self.resolve_service_name(self._reset_client.srv_name)
                    self._abort(f"no start state for trial {p.trial}: the robot's reset service "
                                f"{name} {state} within {c.plant_timeout:g} s (plant_timeout)")
                return
            waiting = [a for a, m in p.marks.items() if self._count[a] <= m]
        elif self._core.running and c.mode == "realtime":
            waiting = list(self._count)
        else:
            return
        since = p.since if p is not None else -math.inf
        for a in waiting:
            silent = now - max(since, self._heard[a])
            if silent > c.plant_timeout:
                what = f"no start state for trial {p.trial}" if p is not None and p.action < 0 else \
                    f"trial {self._core.trial} aborted at step {self._core.step}"
                self._abort(f"{what}: topic {self.resolve_topic_name(c.topics[a].name)} silent for {silent:.1f} s "
                            f"(plant_timeout {c.plant_timeout:g} s)")
                return

    # -- contract side ----------------------------------------------------------------

    def _on_reset(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        core: AdapterCore = self._core
        k = max(core.trial, self._pending.trial if self._pending is not None else -1) + 1
        core.abort()
        self._tick_due = False
        if self._reset_client is not None:
            self._pending = _Pending(k, -1, time.monotonic(), None)
            self._call_robot_reset()
        else:
            self._pending = _Pending(k, -1, time.monotonic(), dict(self._count))
        response.success = True
        response.message = f"trial={k}"
        return response

    def _on_robot_reset(self, k: int, marks: dict[str, int], future: Any) -> None:
        p = self._pending
        if p is None or p.trial != k or p.action >= 0:
            return  # a later reset took over, or the wait was aborted
        result = future.result()
        if result is not None and getattr(result, "success", True) is False:
            self._abort(f"no start state for trial {k}: the robot's reset service answered success=false "
                        f"({getattr(result, 'message', '')!r})")
            return
        # A stepped simulator publishes its reset state before it answers: count from the request.
        p.marks = marks if self._config.mode == "lockstep" else dict(self._count)
        p.since = time.monotonic()
        self._complete_pending()

    def _on_action_lockstep(self, raw: bytes) -> None:
        data = self._action_of(raw)
        if data is None:
            return
        p = self._pending
        if p is not None and p.action >= 0:
            # The robot is still taking the step: a resend of its action is not a new one.
            if (data[0], data[1], data[2]) == (p.trial, p.step, p.action):
                self._dropped["duplicate"] = self._dropped.get("duplicate", 0) + 1
            else:
                self._drop("other_step", data)
            return
        core = self._core
        reason = core.accept_lockstep(*data)
        if reason == "duplicate":
            self._duplicate(data)
        elif reason is not None:
            self._drop(reason, data)
        else:
            self._pending = _Pending(core.trial, data[2], time.monotonic(), dict(self._count), core.step)
            self._command(data[2])

    def _on_action_realtime(self, raw: bytes) -> None:
        data = self._action_of(raw)
        if data is None:
            return
        reason = self._core.accept_realtime(data[0], data[1], data[2], self._now())
        if reason is None:
            self._command(data[2])
        elif reason == "duplicate":
            self._dropped["duplicate"] = self._dropped.get("duplicate", 0) + 1
        else:
            self._drop(reason, data)

    def _on_tick(self) -> None:
        if self._core.running and self._pending is None:
            self._tick_due = True  # a tick that waits for fresh data is taken by the message that brings it
            self._tick()

    def _tick(self) -> None:
        now = self._now()
        c: AdapterConfig = self._config
        if any(now - self._stamp[a] > c.topics[a].max_age for a in self._count):
            return
        values = self._observation()
        if values is None:
            return
        self._tick_due = False
        core = self._core
        self._step(core.realtime_action(now), values)
        if core.running:
            self._command(core.realtime_action(now))

    @property
    def aborted(self) -> int:
        """How many trials the adapter aborted (a silent topic, a reward function that raised, a failed reset)."""
        return self._aborted


def _qos(reliability: str) -> QoSProfile:
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, durability=DurabilityPolicy.VOLATILE,
                      reliability=ReliabilityPolicy.RELIABLE if reliability == "reliable"
                      else ReliabilityPolicy.BEST_EFFORT)


def _usage() -> str:
    return (
        f"usage: {PROG} --ros-args -p config_file:=FILE [-p use_sim_time:=true]\n\n"
        "A robot's or simulator's own topics as a plant on the sutton_rl topic contract (docs/TOPICS.md):\n"
        "the YAML file names the topics, the observation fields, the command of each action, the reward,\n"
        "the end of a trial and the robot's reset service (docs/ROBOTS.md). With use_sim_time:=true the\n"
        "adapter follows a simulator's /clock."
    )


def main(argv: list[str] | None = None) -> int:
    """Run the adapter until SIGINT/SIGTERM; 0 after a signal, 2 for a bad file or parameter (one line)."""
    args = list(sys.argv[1:] if argv is None else argv)
    refused = check_command_line(PROG, args, _usage)
    if refused is not None:
        return refused
    from rclpy.experimental import EventsExecutor

    return run_node(PROG, args, lambda ctx: AdapterNode(context=ctx), EventsExecutor, spin=spin_slice,
                    finish=lambda node: node.flush(), errors=(ValueError, ParameterException),
                    teardown_timeout=TEARDOWN_TIMEOUT_S)


if __name__ == "__main__":
    sys.exit(main())
