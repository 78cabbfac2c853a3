"""Deliberately broken lock-step plants, one fault each, for ``sutton-rl check-plant``'s tests.

Written like ``contract_plant.py`` (from docs/TOPICS.md alone, importing nothing of
sutton_rl): mountain car's interface shape (x in [-1.2, 0.5], v in [-0.07, 0.07],
3 actions, reward -1) on the contract plant's flat-ground dynamics, with a plant-side
``max_steps`` (default 20) so that trials end. ``-p fault:=NAME`` breaks one rule of
the contract (:data:`FAULTS`: fault -> the rule ``check-plant`` must fail, and only it);
``fault:=none`` is a correct plant, ``fault:=beyond_bounds`` one whose observation leaves
the nominal bounds (the ``bounds`` rule warns; nothing fails).

    python test/support/broken_plants.py --ros-args -p fault:=stale_step -r __ns:=/broken1
"""

import math
import sys

import numpy as np
import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from std_msgs.msg import Float64MultiArray, Int64MultiArray
from std_srvs.srv import Trigger

X_MIN, X_GOAL, V_MAX = -1.2, 0.5, 0.07
N_ACTIONS = 3

#: fault -> (the contract rule it breaks, what the plant does wrong).
FAULTS = {
    "none": ("", "nothing: a correct plant"),
    "start_header": ("start_state", "the start state says applied_action 0, not -1"),
    "no_count": ("reset", "every reset answers trial=0 (and the trial index stays 0)"),
    "reward_key": ("one_reply", "the reward carries the step the action was for, not the step reached"),
    "nan_obs": ("observation", "the state of step 3 holds NaN in v (published only; the plant goes on)"),
    "obs_length": ("observation", "from step 5 on the state carries one number more"),
    "stale_step": ("stale_action", "it steps on an action of any step of its trial (lock-step ignores the step)"),
    "bad_index": ("bad_action", "it steps on an out-of-range action index, clipped into range"),
    "bad_status": ("status", "a truncated trial ends with status 3, not 2"),
    "after_end": ("status", "it goes on stepping after status 2"),
    "best_effort": ("qos", "state and reward are published best effort (the learner subscribes reliable)"),
    "wrong_applied": ("applied_action", "applied_action is the action index + 1 (mod 3)"),
    "beyond_bounds": ("", "x is published 0.5 lower: below -1.2 for much of the valley (a WARN, not a fault)"),
    "no_republish": ("", "a duplicate of the last action is dropped, its reply not published again (a WARN)"),
    "crash_bad_action": ("bad_action", "it unpacks k, t, a = data unchecked: a malformed action such as [k, t] "
                                       "raises and the plant process dies (leaves the graph)"),
    "state_first": ("", "each step's state is published before its reward (a WARN of reply_order)"),
}
#: Faults that end the plant: the check stops there, so the rules it had not reached are SKIPped.
ENDS_PLANT = {"crash_bad_action"}


class BrokenPlant(Node):
    """A lock-step plant with one fault (see :data:`FAULTS`)."""

    def __init__(self, context: rclpy.Context) -> None:
        super().__init__("broken_plant", context=context)
        self.fault = self.declare_parameter("fault", "none").value
        seed = self.declare_parameter("seed", 0).value
        self.max_steps = self.declare_parameter("max_steps", 20).value
        if self.fault not in FAULTS:
            raise ValueError(f"fault = {self.fault!r} is not allowed; allowed: {', '.join(FAULTS)}")
        if seed < 0 or self.max_steps < 1:
            raise ValueError(f"seed = {seed} must be >= 0 and max_steps = {self.max_steps} >= 1")
        self.rng = np.random.default_rng(seed)
        self.trial, self.step, self.running = -1, 0, False
        self.last: tuple = (-2, 0, -1, (0, 0.0))  # (action, status, applied, (reward step, r)) of the last step
        self.x, self.v = 0.0, 0.0
        reliable = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE,
                              durability=DurabilityPolicy.VOLATILE)
        out = reliable
        if self.fault == "best_effort":
            out = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.BEST_EFFORT,
                             durability=DurabilityPolicy.VOLATILE)
        self.pub_reward = self.create_publisher(Float64MultiArray, "reward", out)
        self.pub_state = self.create_publisher(Float64MultiArray, "state", out)
        self.create_subscription(Int64MultiArray, "action", self.on_action, reliable)
        self.create_service(Trigger, "reset", self.on_reset)

    def publish_state(self, status: int, applied: int) -> None:
        data = [float(self.trial), float(self.step), float(status), float(applied), self.x, self.v]
        if self.fault == "beyond_bounds":
            data[4] -= 0.5
        if self.fault == "nan_obs" and self.step == 3:
            data[5] = math.nan
        if self.fault == "obs_length" and self.step >= 5:
            data.append(0.0)
        self.pub_state.publish(Float64MultiArray(data=data))

    def on_reset(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        self.trial = 0 if self.fault == "no_count" else self.trial + 1
        self.step, self.running = 0, True
        self.x, self.v = float(self.rng.uniform(-1.0, 0.0)), 0.0
        self.publish_state(0, 0 if self.fault == "start_header" else -1)
        response.success, response.message = True, f"trial={self.trial}"
        return response

    def accept(self, data: list[int]) -> bool:
        if self.fault == "crash_bad_action":
            k, t, a = data  # no length check: [k, t] raises ValueError out of spin, and the process ends
        if len(data) != 3:
            return False
        if not self.running and not (self.fault == "after_end" and self.trial >= 0):
            return False
        if data[0] != self.trial:
            return False
        if data[1] != self.step and self.fault != "stale_step":
            return False
        return 0 <= data[2] < N_ACTIONS or self.fault == "bad_index"

    def on_action(self, msg: Int64MultiArray) -> None:
        data = list(msg.data)
        if self.fault != "no_republish" and self.step >= 1 and data == [self.trial, self.step - 1, self.last[0]]:
            _, status, applied, reward = self.last  # a duplicate: the step's reply again (docs/TOPICS.md)
            self.pub_reward.publish(Float64MultiArray(data=[float(self.trial), float(reward[0]), reward[1]]))
            self.publish_state(status, applied)
            return
        if not self.accept(data):
            return
        a = min(max(data[2], 0), N_ACTIONS - 1)
        self.v = min(max(0.95 * self.v + 0.002 * (a - 1), -V_MAX), V_MAX)
        self.x = min(max(self.x + self.v, X_MIN), X_GOAL)
        if self.x == X_MIN:
            self.v = 0.0
        self.step += 1
        status = 1 if self.x >= X_GOAL else 2 if self.step >= self.max_steps else 0
        if status == 2 and self.fault == "bad_status":
            status = 3
        self.running = status == 0
        reward_step = self.step - 1 if self.fault == "reward_key" else self.step
        applied = (a + 1) % N_ACTIONS if self.fault == "wrong_applied" else a
        self.last = (a, status, applied, (reward_step, -1.0))  # kept for a duplicate of the action applied
        if self.fault == "state_first":
            self.publish_state(status, applied)
        self.pub_reward.publish(Float64MultiArray(data=[float(self.trial), float(reward_step), -1.0]))
        if self.fault != "state_first":
            self.publish_state(status, applied)


def main(argv: list[str]) -> int:
    context = rclpy.Context()
    rclpy.init(args=argv, context=context, signal_handler_options=SignalHandlerOptions.ALL)
    node = None
    try:
        try:
            node = BrokenPlant(context)
        except ValueError as exc:
            print(f"broken_plants: {exc}", file=sys.stderr)
            return 2
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        try:
            executor.spin()
        except (ExternalShutdownException, KeyboardInterrupt):
            pass
        except RuntimeError:
            # rclpy's signal handler shuts the context down from its own thread; a wait set
            # being made that moment fails with RCLError "the given context is not valid"
            # (ros2/ros2cli#854; seen here once under two test suites' load): an end, not a fault.
            if context.ok():
                raise
        return 0
    finally:
        if node is not None:
            node.destroy_node()
        context.try_shutdown()


if __name__ == "__main__":
    sys.exit(main(sys.argv))
