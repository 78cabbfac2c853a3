"""``sutton-rl check-plant`` / ``ros2 run sutton_rl check_plant``: is this plant a contract plant?

The checker takes the learner's place for a few trials with any plant on the graph (its
namespace: ``--ros-args -r __ns:=/x``), then prints one line per rule of
:data:`sutton_rl.contract.PLANT_RULES`: PASS, WARN or FAIL with the evidence (INFO for a
measurement, SKIP for a rule it could not reach), and exits 1 on any FAIL::

    sutton-rl check-plant --ros-args -r __ns:=/pair1 -p trials:=3 -p task:=mountain_car

It reads the plant's endpoints and their QoS from the graph, calls ``reset``, waits
``idle`` s without an action (a real-time plant steps anyway: that tells the timing
mode), drives ``steps`` steps per trial with the ``policy``, and once per run probes the
plant with actions it must ignore (another trial's or step's, out-of-range, malformed)
and with an action after a trial's end.  This node only records what it sees
(:class:`sutton_rl.plant_observations.Observations`); :func:`sutton_rl.conformance.judge` decides.

The check is a generator: each ``yield`` is a wait (a condition and a deadline), so the
whole run is spun by :func:`sutton_rl.ros.main.run_node` in short slices and a signal
ends it at once, as for every node program.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable, Generator
from dataclasses import dataclass

import numpy as np
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.exceptions import ParameterException
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import (
    DurabilityPolicy,
    LivelinessPolicy,
    QoSCompatibility,
    QoSProfile,
    ReliabilityPolicy,
    qos_check_compatible,
)
from std_msgs.msg import Float64MultiArray, Int64MultiArray
from std_srvs.srv import Trigger

from sutton_rl import contract
from sutton_rl.conformance import failed, judge, report
from sutton_rl.plant_observations import (  # noqa: F401 - CheckConfig re-exported
    CONFIRM,
    DRIVE,
    LOCKSTEP,
    POLICIES,
    PROBE,
    RANGES,
    REALTIME,
    CheckConfig,
    Endpoint,
    Msg,
    Observations,
    Probe,
    ResetCall,
    Sent,
)
from sutton_rl.ros.discovery import node_known
from sutton_rl.ros.main import run_node
from sutton_rl.ros.params import check_command_line, declare
from sutton_rl.ros.qos import STEP_QOS

PROG = "sutton-rl check-plant"
#: An action index no plant has (an out-of-range probe).
BIG_ACTION = 2**31
#: The action the probes' confirmations and the ``zero`` policy send.
CONFIRM_ACTION = 0
#: Subscriber / publisher profiles that match any plant's offer: used to keep observing a
#: plant whose QoS the learner's side cannot match (the ``qos`` rule reports that).
ANY_PUBLISHER = QoSProfile(depth=contract.STEP_DEPTH, reliability=ReliabilityPolicy.BEST_EFFORT,
                           durability=DurabilityPolicy.VOLATILE)
ANY_SUBSCRIPTION = QoSProfile(depth=contract.STEP_DEPTH, reliability=ReliabilityPolicy.RELIABLE,
                              durability=DurabilityPolicy.TRANSIENT_LOCAL)

#: The parameters: default, description, (low, high) for numbers.
PARAMETERS: dict[str, tuple[object, str, tuple[float, float] | None]] = {
    "trials": (3, "trials to drive (each begins with a reset call)", RANGES["trials"]),
    "steps": (50, "steps driven per trial at most (the probes come at step 2)", RANGES["steps"]),
    "policy": ("random", "random (uniform over the actions) or zero (always action 0)", None),
    "seed": (0, "seed of the random policy", RANGES["seed"]),
    "task": ("", "a registered task whose action count and bounds to check against ('' for none)", None),
    "n_actions": (0, "the plant's action count (0: the task's, else unknown: actions 0 and 1 are used)",
                  RANGES["n_actions"]),
    "low": (Parameter.Type.DOUBLE_ARRAY, "the learner's tile bounds, low per dimension (empty: the task's)", None),
    "high": (Parameter.Type.DOUBLE_ARRAY, "the learner's tile bounds, high per dimension (empty: the task's)", None),
    "timeout": (5.0, "seconds to wait for a reset answer or for the plant's next state", RANGES["timeout"]),
    "wait": (10.0, "seconds to wait for the plant's topics and reset service to appear", RANGES["wait"]),
    "idle": (1.0, "seconds without an action after the first start state (a real-time plant steps)", RANGES["idle"]),
    "window": (0.25, "seconds a probe window stays open for the plant to (wrongly) step", RANGES["window"]),
}


@dataclass
class _Wait:
    cond: Callable[[], bool]
    deadline: float


class PlantChecker(Node):
    """The checking node: drives the plant, records :attr:`obs`; :attr:`finished` when done."""

    def __init__(self, **kwargs) -> None:
        super().__init__("check_plant", **kwargs)
        values = {}
        for name, (default, doc, rng) in PARAMETERS.items():
            d = ParameterDescriptor(description=doc, read_only=True)
            if rng is not None and isinstance(default, float):
                d.floating_point_range = [FloatingPointRange(from_value=rng[0], to_value=rng[1], step=0.0)]
            elif rng is not None:
                d.integer_range = [IntegerRange(from_value=int(rng[0]), to_value=int(rng[1]), step=0)]
            if name == "policy":
                d.additional_constraints = "one of " + ", ".join(POLICIES)
            values[name] = declare(self, name, default, d)
        values["low"] = tuple(values["low"] or ())
        values["high"] = tuple(values["high"] or ())
        self.cfg = CheckConfig(**values)
        c = self.cfg
        self.obs = Observations(namespace=self.get_namespace(), n_actions=c.n_known,
                                low=c.low or None, high=c.high or None, idle=c.idle, timeout=c.timeout)
        self.rng = np.random.default_rng(c.seed)
        self.finished = False
        self._seg = -1
        self._by_key: dict[tuple[int, int], dict[int, Msg]] = {}  # (seg, trial) -> step -> first state
        self._last_arrival = -math.inf
        self._started: set[int] = set()  # segments whose start state came
        self._rewarded: set[tuple[int, int, int]] = set()  # (segment, trial, step) of the rewards in
        self._closed = False  # the check is over: what comes now is not looked at
        self._probed: set[str] = set()
        self._names = {n: self.resolve_topic_name(n) for n in (contract.STATE, contract.REWARD, contract.ACTION)}
        self._reset_name = self.resolve_service_name(contract.RESET)
        self._client = None  # created once the plant is found: a client would look like a server to the graph
        self._next_look = -math.inf
        self._next_watch = -math.inf
        self._absent_since: float | None = None  # the plant's endpoints not on the graph since then
        self._pub = None
        self._subs: list = []
        self._script = self._check()
        self._wait: _Wait | None = next(self._script)

    # -- the spin loop's side -------------------------------------------------------
    def advance(self) -> None:
        """Resume the check past every wait that is over (its condition holds or its deadline passed)."""
        self._watch()
        w = self._wait
        while w is not None:
            ok = w.cond()
            if not ok and time.monotonic() < w.deadline:
                return
            try:
                w = self._script.send(ok)
            except StopIteration:
                w = None
                self.finished = True
            self._wait = w

    @staticmethod
    def _until(cond: Callable[[], bool], timeout: float) -> Generator[_Wait, bool, bool]:
        ok = yield _Wait(cond, time.monotonic() + timeout)
        return ok

    def _sleep(self, seconds: float) -> Generator[_Wait, bool, None]:
        yield _Wait(lambda: False, time.monotonic() + seconds)

    # -- messages -------------------------------------------------------------------
    def _segment_of(self, data: tuple[float, ...], reward: bool) -> int:
        """The segment a message belongs to: the current one, or the one before for a straggler.

        A plant's messages of the trial before a reset can arrive after the reset call (a
        real-time plant steps until the call is served; a reward may trail its state, no
        order holds across topics).  A step past 0 that comes before this segment's start
        state is the last trial's; so is a reward whose state the last segment has, still
        without its reward, and this one not yet.
        """
        seg = self._seg
        k = Msg(0.0, seg, data).key()
        if self._closed or k is None or k[1] == 0 or seg == 0:
            return seg
        if seg not in self._started:
            return seg - 1
        if (reward and k[1] in self._by_key.get((seg - 1, k[0]), {}) and (seg - 1, *k) not in self._rewarded
                and k[1] not in self._by_key.get((seg, k[0]), {})):
            return seg - 1
        return seg

    def _on_state(self, msg: Float64MultiArray, info: dict) -> None:
        if self._closed:
            return
        data = tuple(msg.data)
        m = Msg(time.monotonic(), self._segment_of(data, False), data, _source_time(info))
        self.obs.states.append(m)
        self._last_arrival = m.t
        k = m.key()
        if k is not None:
            self._by_key.setdefault((m.seg, k[0]), {}).setdefault(k[1], m)
            if k[1] == 0:
                self._started.add(m.seg)

    def _on_reward(self, msg: Float64MultiArray, info: dict) -> None:
        if self._closed:
            return
        data = tuple(msg.data)
        m = Msg(time.monotonic(), self._segment_of(data, True), data, _source_time(info))
        self.obs.rewards.append(m)
        if m.key() is not None:
            self._rewarded.add((m.seg, *m.key()))

    def _send(self, data: tuple[int, ...], purpose: str) -> None:
        self.obs.sent.append(Sent(time.monotonic(), self._seg, data, purpose))
        self._pub.publish(Int64MultiArray(data=list(data)))

    def _latest(self, trial: int) -> Msg | None:
        steps = self._by_key.get((self._seg, trial))
        return steps[max(steps)] if steps else None

    def _has(self, trial: int, step: int) -> bool:
        return step in self._by_key.get((self._seg, trial), {})

    def _action(self) -> int:
        if self.cfg.policy == "zero":
            return CONFIRM_ACTION
        return int(self.rng.integers(0, self.cfg.n_known or 2))

    def _silent(self, on: str, came: Callable[[], bool]) -> Generator[_Wait, bool, bool]:
        """After a wait that timed out, as long again (a late answer is latency, not silence); True: it never came.

        Then the check stops there, recording when and what it waited for (``gave_up``), and
        whether the plant was off the graph: the judge asks whether a probe explains it.
        """
        if not self._gone():
            yield from self._until(lambda: came() or self._gone(), self.cfg.timeout)
        if came():
            return False
        self.obs.gave_up, self.obs.gave_up_on = time.monotonic(), on
        self.obs.left = self._absent_since
        return True

    # -- the graph ------------------------------------------------------------------
    def _watch(self) -> None:
        """Once connected, 20 times a second: is any of the plant's endpoints still on the graph?"""
        now = time.monotonic()
        if self._pub is None or self.obs.gave_up is not None or now < self._next_watch:
            return
        self._next_watch = now + 0.05
        n = self._names
        present = (self.count_publishers(n[contract.STATE]) + self.count_publishers(n[contract.REWARD])
                   + self.count_subscribers(n[contract.ACTION])) > 0
        self._absent_since = None if present else (self._absent_since or now)

    def _gone(self) -> bool:
        """The plant has been off the graph for two looks (a lost plant ends the wait at once)."""
        return self._absent_since is not None and time.monotonic() - self._absent_since >= 0.1

    def _reset_servers(self) -> list[Endpoint]:
        """The nodes serving reset, with the types they serve it as (by node: a client is no server)."""
        out = []
        for name, ns in self.get_node_names_and_namespaces():
            if (name, ns) == (self.get_name(), self.get_namespace()):
                continue
            try:
                services = self.get_service_names_and_types_by_node(name, ns)
            except Exception:  # noqa: BLE001 - a node that left the graph meanwhile
                continue
            out += [Endpoint(f"{ns.rstrip('/')}/{name}", t) for srv, types in services if srv == self._reset_name
                    for t in types]
        return out

    def _named(self) -> bool:
        """The graph names the node of each endpoint (discovery fills that in a moment after the endpoint)."""
        n = self._names
        infos = (self.get_publishers_info_by_topic(n[contract.STATE])
                 + self.get_publishers_info_by_topic(n[contract.REWARD])
                 + self.get_subscriptions_info_by_topic(n[contract.ACTION]))
        return all(node_known(i) for i in infos)

    def _graph_complete(self) -> bool:
        now = time.monotonic()
        if now < self._next_look:  # the by-node lookups cost: look ten times a second
            return False
        self._next_look = now + 0.1
        n = self._names
        return (self.count_publishers(n[contract.STATE]) > 0 and self.count_publishers(n[contract.REWARD]) > 0
                and self.count_subscribers(n[contract.ACTION]) > 0 and bool(self._reset_servers()))

    def _read_graph(self) -> None:
        obs, n = self.obs, self._names
        learner = _contract_part(STEP_QOS)
        me = (self.get_name(), self.get_namespace())

        def endpoints(infos, as_publisher: bool) -> list[Endpoint]:
            out = []
            for i in infos:
                if (i.node_name, i.node_namespace) == me:
                    continue
                # Only what the contract fixes, reliability and durability, is compared: the
                # graph reports the other policies in a form the check misreads (an infinite
                # deadline as "has a deadline").
                q = _contract_part(i.qos_profile)
                pub, sub = (q, learner) if as_publisher else (learner, q)
                compat, reason = qos_check_compatible(pub, sub)
                level = {QoSCompatibility.OK: "ok", QoSCompatibility.WARNING: "warning"}.get(compat, "error")
                out.append(Endpoint(f"{i.node_namespace.rstrip('/')}/{i.node_name}", i.topic_type,
                                    _describe(i.qos_profile), level, reason))
            return out

        obs.state_pubs = endpoints(self.get_publishers_info_by_topic(n[contract.STATE]), True)
        obs.reward_pubs = endpoints(self.get_publishers_info_by_topic(n[contract.REWARD]), True)
        obs.action_subs = endpoints(self.get_subscriptions_info_by_topic(n[contract.ACTION]), False)
        obs.reset_servers = self._reset_servers()

    def _connect(self) -> None:
        obs = self.obs
        # Observe with the learner's profile when the learner could; else with one that
        # matches anything, so the other rules are still checked (``qos`` fails alone).
        sub_qos = STEP_QOS if all(e.compatible != "error" for e in obs.state_pubs + obs.reward_pubs) else ANY_PUBLISHER
        pub_qos = STEP_QOS if all(e.compatible != "error" for e in obs.action_subs) else ANY_SUBSCRIPTION
        self._subs = [self.create_subscription(Float64MultiArray, contract.STATE, self._on_state, sub_qos),
                      self.create_subscription(Float64MultiArray, contract.REWARD, self._on_reward, sub_qos)]
        self._pub = self.create_publisher(Int64MultiArray, contract.ACTION, pub_qos)
        self._client = self.create_client(Trigger, contract.RESET)

    def _connected(self) -> bool:
        return (all(s.get_publisher_count() > 0 for s in self._subs) and self._pub.get_subscription_count() > 0
                and self._client.service_is_ready())

    # -- the check ------------------------------------------------------------------
    def _check(self) -> Generator[_Wait, bool, None]:
        obs, c = self.obs, self.cfg
        yield from self._until(self._graph_complete, c.wait)
        yield from self._until(self._named, min(c.wait, 2.0))
        self._read_graph()
        if not (obs.state_pubs and obs.reward_pubs and obs.action_subs and obs.reset_servers):
            obs.skipped = f"the plant's topics and reset service were not all on the graph within {c.wait:g} s"
            return
        want = contract.TOPICS
        if any(e.type != want[contract.STATE].type for e in obs.state_pubs + obs.reward_pubs) or \
                any(e.type != want[contract.ACTION].type for e in obs.action_subs) or \
                all(e.type != contract.TRIGGER for e in obs.reset_servers):
            obs.skipped = "the plant's message or service types are not the contract's"
            return
        self._connect()
        if not (yield from self._until(self._connected, c.wait)):
            obs.skipped = f"the plant's topics did not match this checker's within {c.wait:g} s"
            return
        yield from self._sleep(contract.DISCOVERY_SETTLE_S)  # the reply path may still be unmatched
        for i in range(c.trials):
            k = yield from self._reset()
            if k is None:
                break
            if i == 0:
                stepped = yield from self._until(lambda k=k: (self._latest(k) is not None
                                                              and self._latest(k).key()[1] >= 1), c.idle)
                obs.mode = REALTIME if stepped else LOCKSTEP
            go_on = yield from (self._drive_lockstep(k) if obs.mode == LOCKSTEP else self._drive_realtime(k))
            if not go_on:
                break
        # Late rewards and duplicates: wait until each state has its reward, a moment, and
        # again (a real-time plant goes on stepping); then stop looking at once, between two
        # callbacks, so no state is kept without the chance of its reward.
        yield from self._until(self._rewards_in, 1.0)
        yield from self._sleep(c.window)
        yield from self._until(self._rewards_in, 1.0)
        self._closed = True

    def _rewards_in(self) -> bool:
        """Every state of this segment (past step 0) has its reward."""
        seg = self._seg
        s = {m.key() for m in self.obs.states if m.seg == seg and m.key() is not None and m.key()[1] >= 1}
        r = {m.key() for m in self.obs.rewards if m.seg == seg and m.key() is not None}
        return s <= r

    def _reset(self) -> Generator[_Wait, bool, int | None]:
        """Call reset; the trial to drive (the answer's, else the start state's), or None to stop."""
        c = self.cfg
        # The last step's reward may trail its state (no order across topics): let it come
        # in this trial's segment before the next begins.
        yield from self._until(self._rewards_in, min(c.timeout, 1.0))
        self._seg += 1
        call = ResetCall(self._seg, time.monotonic())
        self.obs.resets.append(call)
        future = self._client.call_async(Trigger.Request())
        answered = yield from self._until(future.done, c.timeout)
        if not answered and len(self.obs.resets) == 1:
            # The very first answer may be lost on a reply path still matching (see
            # contract.DISCOVERY_SETTLE_S): ask once more, in a segment of its own.
            self._client.remove_pending_request(future)
            self._seg += 1
            call.seg, call.retried, call.t = self._seg, True, time.monotonic()
            future = self._client.call_async(Trigger.Request())
            answered = yield from self._until(future.done, c.timeout)
        if not answered:
            late = not (yield from self._silent(f"no answer to reset call {len(self.obs.resets)} within "
                                                f"{2 * c.timeout:g} s", future.done))
            if late:  # answered, too late for a learner (reset_latency): stop here
                call.answered, call.success = time.monotonic(), bool(future.result().success)
                call.message = str(future.result().message)
            else:
                self._client.remove_pending_request(future)
            return None
        response = future.result()
        call.success, call.message = bool(response.success), str(response.message)
        call.answered = time.monotonic()
        seg = self._seg

        def start() -> Msg | None:
            return next((m for m in self.obs.states if m.seg == seg and m.key() is not None and m.key()[1] == 0), None)

        yield from self._until(lambda: start() is not None or self._gone(), c.timeout)
        first = start()
        if first is None:
            yield from self._silent(f"no start state within {2 * c.timeout:g} s of the reset answer",
                                    lambda: start() is not None)
            return None
        try:
            k = contract.parse_reset_answer(call.message)
        except ValueError:
            k = None
        return first.key()[0] if k is None or k != first.key()[0] else k

    def _drive_lockstep(self, k: int) -> Generator[_Wait, bool, bool]:
        """Drive trial ``k`` of a lock-step plant; False when the plant stalled."""
        obs, c = self.obs, self.cfg
        for _ in range(c.steps):
            st = self._latest(k)
            t = st.key()[1]
            if len(st.data) > 2 and st.data[2] != contract.STATUS_RUNNING:
                yield from self._probe_after_end(k, t)
                return True
            if t >= 2 and {"stale_action", "bad_action"} - self._probed:
                for rule in ("stale_action", "bad_action"):
                    if rule not in self._probed:
                        self._probed.add(rule)
                        if not (yield from self._probe_lockstep(rule, k, t)):
                            return False
                        t = self._latest(k).key()[1]
                continue
            if t >= 2 and "republish" not in self._probed:
                self._probed.add("republish")
                yield from self._probe_republish(k, t)
                continue
            a = self._action()
            sent = time.monotonic()
            self._send((k, t, a), DRIVE)
            if not (yield from self._until(lambda t=t: self._has(k, t + 1) or self._gone(), c.timeout)) \
                    or not self._has(k, t + 1):
                obs.stalls.append(f"no state [{k}, {t + 1}, …] within {c.timeout:g} s of action [{k}, {t}, {a}]")
                yield from self._silent(obs.stalls[-1], lambda t=t: self._has(k, t + 1))
                return False
            obs.drive_steps += 1
            obs.drive_time += time.monotonic() - sent
        return True

    def _probes(self, rule: str, k: int, t: int, p: int) -> tuple[tuple[int, ...], ...]:
        if rule == "stale_action":
            out = [(k + 1, t, p)] + ([(k - 1, t, p)] if k >= 1 else [])
            if self.obs.mode == LOCKSTEP:
                out += [(k, t - 1, p), (k, t + 1, p)]
            return tuple(out)
        bad = [(k, t, -1), (k, t, BIG_ACTION)] + ([(k, t, self.cfg.n_known)] if self.cfg.n_known else [])
        return tuple(bad + [(k, t), (k, t, p, 0)])

    def _settle(self) -> Generator[_Wait, bool, None]:
        """Wait until no state came for a window (what a probe set off has arrived)."""
        w = self.cfg.window
        end = time.monotonic() + self.cfg.timeout
        while True:
            last = self._last_arrival
            yield from self._sleep(w)
            if self._last_arrival == last or time.monotonic() > end:
                return

    def _probe_lockstep(self, rule: str, k: int, t: int) -> Generator[_Wait, bool, bool]:
        p = 1 if CONFIRM_ACTION != 1 else 0
        probe = Probe(rule, self._seg, k, t, time.monotonic(), self._probes(rule, k, t, p), p)
        self.obs.probes.append(probe)
        # One at a time, a window apart, watching the graph: a plant that leaves after one is
        # seen gone before the next goes out, so the judge can name it.
        for d in probe.probes:
            self._send(d, PROBE + rule)
            yield from self._until(self._gone, self.cfg.window)
        # The valid action: a correct plant steps on it now (and only now).
        probe.confirm, probe.t1 = CONFIRM_ACTION, time.monotonic()
        self._send((k, t, CONFIRM_ACTION), CONFIRM)
        ok = yield from self._until(lambda: self._has(k, t + 1) or self._gone(), self.cfg.timeout)
        ok = ok and self._has(k, t + 1)
        if ok:
            yield from self._settle()
        probe.t2 = time.monotonic()
        if not ok:
            self.obs.stalls.append(f"no state [{k}, {t + 1}, …] within {self.cfg.timeout:g} s of action "
                                   f"[{k}, {t}, {CONFIRM_ACTION}]")
            yield from self._silent(self.obs.stalls[-1], lambda: self._has(k, t + 1))
        return ok

    def _probe_republish(self, k: int, t: int) -> Generator[_Wait, bool, None]:
        """Once per run (lock-step): the duplicate of the action that led to step t; its reply should come again.

        The duplicate is of the action this checker sent for step t - 1, as a learner resends its own.
        """
        seg = self._seg
        sent = self.obs.driven(seg, k, t - 1, time.monotonic())
        a = int(sent.data[2]) if sent is not None else int(self._latest(k).data[contract.STATE_APPLIED])

        def again() -> bool:
            return sum(1 for m in self.obs.states if m.seg == seg and m.key() == (k, t)) >= 2

        yield from self._sleep(contract.REPUBLISH_MIN_INTERVAL_S)  # past the plant's limit since the step
        probe = Probe("republish", seg, k, t, time.monotonic(), ((k, t - 1, a),), a)
        self.obs.probes.append(probe)
        self._send((k, t - 1, a), PROBE + "republish")
        yield from self._until(again, self.cfg.window + 0.5)
        yield from self._settle()
        probe.t1 = probe.t2 = time.monotonic()

    def _probe_after_end(self, k: int, t: int) -> Generator[_Wait, bool, None]:
        """Once per run: an action for the step after status 1 or 2 must not make the plant step."""
        if "status" in self._probed:
            return
        self._probed.add("status")
        probe = Probe("status", self._seg, k, t, time.monotonic(), ((k, t, CONFIRM_ACTION),), CONFIRM_ACTION)
        self.obs.probes.append(probe)
        self._send((k, t, CONFIRM_ACTION), PROBE + "status")
        yield from self._sleep(self.cfg.window)
        probe.t1 = probe.t2 = time.monotonic()

    def _realtime_value(self) -> int:
        """A valid action index for real-time probes: not the one sent, not one the plant applied unasked.

        What it applied before the first action was sent is its safe action (real-time
        plants apply it when the learner is silent): a probe using it would prove nothing.
        """
        first = min((s.t for s in self.obs.sent), default=math.inf)
        unasked = {int(m.data[3]) for m in self.obs.states if len(m.data) > 3 and m.key() is not None
                   and m.key()[1] >= 1 and math.isfinite(m.data[3]) and m.t < first}
        n = self.cfg.n_known or 2
        for v in range(n - 1, 0, -1):
            if v != CONFIRM_ACTION and v not in unasked:
                return v
        return 1

    def _drive_realtime(self, k: int) -> Generator[_Wait, bool, bool]:
        """Drive trial ``k`` of a real-time plant: an action at each state it publishes."""
        obs, c = self.obs, self.cfg
        for _ in range(c.steps):
            st = self._latest(k)
            t = st.key()[1]
            if len(st.data) > 2 and st.data[2] != contract.STATUS_RUNNING:
                yield from self._probe_after_end(k, t)
                return True
            if t >= 2 and {"stale_action", "bad_action"} - self._probed:
                rule = "stale_action" if "stale_action" not in self._probed else "bad_action"
                self._probed.add(rule)
                yield from self._probe_realtime(rule, k)
                continue
            self._send((k, t, self._action()), DRIVE)
            if not (yield from self._until(lambda t=t: self._latest(k).key()[1] > t or self._gone(), c.timeout)) \
                    or self._latest(k).key()[1] <= t:
                obs.stalls.append(f"no state after [{k}, {t}, …] within {c.timeout:g} s (real-time)")
                yield from self._silent(obs.stalls[-1], lambda t=t: self._latest(k).key()[1] > t)
                return False
        return True

    def _probe_realtime(self, rule: str, k: int) -> Generator[_Wait, bool, None]:
        c = self.cfg
        t = self._latest(k).key()[1]
        # Prime: the latest valid action is CONFIRM_ACTION before the probes go out, and the
        # plant has applied it. A state that merely follows the CONFIRM may still apply the last
        # driving action (the CONFIRM late by a tick on a loaded machine), and that random
        # action may be the probe's value: the window would then blame the probe for it.
        self._send((k, t, CONFIRM_ACTION), CONFIRM)

        def confirmed() -> bool:
            st = self._latest(k)
            return st.key()[1] > t and len(st.data) > 3 and st.data[3] == CONFIRM_ACTION

        yield from self._until(confirmed, c.timeout)
        t = self._latest(k).key()[1]
        p = self._realtime_value()
        probe = Probe(rule, self._seg, k, t, time.monotonic(), self._probes(rule, k, t, p), p, CONFIRM_ACTION)
        self.obs.probes.append(probe)
        for d in probe.probes:
            self._send(d, PROBE + rule)
        hz = _rate(self.obs, self._seg) or 1.0
        end = time.monotonic() + max(c.window, 3.0 / hz)
        while time.monotonic() < end:
            st = self._latest(k)
            s = st.key()[1]
            if len(st.data) > 2 and st.data[2] != contract.STATUS_RUNNING:
                break
            self._send((k, s, CONFIRM_ACTION), CONFIRM)  # keep the valid command fresh
            yield from self._until(lambda s=s: self._latest(k).key()[1] > s, max(0.0, end - time.monotonic()))
        probe.t1 = probe.t2 = time.monotonic()


def _rate(obs: Observations, seg: int) -> float | None:
    ts = [m.t for m in obs.states if m.seg == seg and m.key() is not None and m.key()[1] >= 1]
    return (len(ts) - 1) / (ts[-1] - ts[0]) if len(ts) >= 2 and ts[-1] > ts[0] else None


def _source_time(info: dict) -> int | None:
    """The writer's source timestamp of a message (ns), from rclpy's message info; None when the middleware gives 0."""
    t = info.get("source_timestamp") if isinstance(info, dict) else None
    return int(t) if t else None


def _contract_part(q: QoSProfile) -> QoSProfile:
    """The policies of ``q`` the contract fixes (reliability, durability); the others as DDS's defaults."""
    return QoSProfile(depth=contract.STEP_DEPTH, reliability=q.reliability, durability=q.durability,
                      liveliness=LivelinessPolicy.AUTOMATIC)


def _describe(q: QoSProfile) -> str:
    rel = {ReliabilityPolicy.RELIABLE: "reliable", ReliabilityPolicy.BEST_EFFORT: "best effort"}.get(
        q.reliability, str(q.reliability.name).lower())
    dur = {DurabilityPolicy.VOLATILE: "volatile", DurabilityPolicy.TRANSIENT_LOCAL: "transient local"}.get(
        q.durability, str(q.durability.name).lower())
    return f"{rel}, {dur}"


def _usage() -> str:
    rows = "\n".join(f"  {name:<10} {doc}" for name, (_, doc, _) in PARAMETERS.items())
    rules = "\n".join(f"  {r.id:<15} {r.text}" for r in contract.PLANT_RULES)
    return (f"usage: {PROG} [--ros-args -r __ns:=/NS -p NAME:=VALUE ...]\n"
            "       ros2 run sutton_rl check_plant [--ros-args ...]\n\n"
            "Drive the plant in namespace NS for a few trials and check it against the topic\n"
            "contract (docs/TOPICS.md): one line per rule, PASS / WARN / FAIL with the evidence;\n"
            "exit status 1 on any FAIL, 2 for bad parameters.\n\n"
            f"parameters:\n{rows}\n\nrules (sutton_rl/contract.py):\n{rules}")


def main(argv: list[str] | None = None) -> int:
    """``sutton-rl check-plant``: 0 when no rule failed, 1 when one did, 2 for bad arguments, 130 interrupted."""
    args = list(sys.argv[1:] if argv is None else argv)
    refused = check_command_line(PROG, args, _usage)
    if refused is not None:
        return refused
    made: list[PlantChecker] = []

    def make(context) -> PlantChecker:
        made.append(PlantChecker(context=context))
        return made[-1]

    def spin(node: PlantChecker, executor, timeout: float) -> None:
        executor.spin_once(timeout_sec=min(timeout, 0.01))
        node.advance()

    status = run_node(PROG, args, make, SingleThreadedExecutor, spin=spin, done=lambda n: n.finished,
                      errors=(ValueError, ParameterException))
    if status or not made:
        return status or 2
    checker = made[0]
    if not checker.finished:
        print(f"{PROG}: interrupted before the check was done", file=sys.stderr)
        return 130
    verdicts = judge(checker.obs)
    print(report(checker.obs, verdicts), flush=True)
    return 1 if failed(verdicts) else 0


if __name__ == "__main__":
    sys.exit(main())
