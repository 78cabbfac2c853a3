"""A stand-in robot for the topic adapter's tests: mountain car behind a robot's own topics.

No contract here: it speaks like a simulated robot. It publishes ``sensor_msgs/JointState``
on ``joint_states`` (one joint ``car``: position x, velocity v, effort the throttle applied),
takes ``geometry_msgs/Twist`` on ``cmd_vel`` (``linear.x`` rounded to -1, 0 or +1 is the
throttle), is reset by ``std_srvs/Empty`` on ``reset_simulation`` and publishes its own
simulated time on ``/clock`` (``dt`` s of simulated time per physics step). The dynamics are
sutton_rl_env's mountain car (its compiled ``reset``/``step``) with the start states of
``sutton_rl.core.rng.stream_states(seed)``: the plant node's with that seed, so a learner
through the adapter takes the steps it takes on our plant node.

Two modes (``-p mode:=...``):

* ``stepped`` (default): one physics step per command message, then ``/clock`` and
  ``joint_states`` (a simulator stepped by its client, as fast as the messages go; the
  adapter's ``mode: lockstep``);
* ``free``: one physics step every ``dt / speed`` s of wall time with the latest command
  (simulated time runs ``speed`` times faster than the wall; the adapter's ``mode: realtime``
  with ``use_sim_time:=true``).

``-p silent_step:=N``: from its N-th physics step (counted since start) until the next reset
it publishes no ``joint_states`` (a robot topic that stops mid-trial). ``-p start:=valley``
and the other mountain-car start options as for our plant (``plant.start``).

    python test/support/standin_robot.py --ros-args -p seed:=3 -r __ns:=/robot1
"""

from __future__ import annotations

import sys

import numpy as np
import rclpy
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Twist
from rclpy.executors import ExternalShutdownException
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from rclpy.task import Future
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_srvs.srv import Empty

from sutton_rl.core.rng import stream_states
from sutton_rl_env.mountain_car import MountainCarConfig, reset, step

QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE,
                 durability=DurabilityPolicy.VOLATILE)


class StandInRobot(Node):
    """Mountain car as a simulated robot (see the module docstring)."""

    def __init__(self, context: rclpy.Context) -> None:
        super().__init__("standin_robot", context=context)
        seed = self.declare_parameter("seed", 0).value
        self.mode = self.declare_parameter("mode", "stepped").value
        self.dt = self.declare_parameter("dt", 0.05).value
        speed = self.declare_parameter("speed", 1.0).value
        self.silent_step = self.declare_parameter("silent_step", -1).value
        start = self.declare_parameter("start", "uniform").value
        if self.mode not in ("stepped", "free") or self.dt <= 0 or speed <= 0:
            raise ValueError(f"mode = {self.mode!r} (stepped or free), dt = {self.dt}, speed = {speed} (> 0)")
        self.params = MountainCarConfig(start=start).to_params()
        self.rng = stream_states(seed)
        # Load the compiled kernels now (on copies), not in the first reset call: under load a
        # first call that compiles was measured to take longer than an adapter's 0.5 s plant_timeout.
        scratch = np.zeros(2)
        reset(scratch, self.params, self.rng.copy())
        step(scratch, 1, self.params, self.rng.copy())
        self.x = np.array([-0.5, 0.0])  # at rest until the first reset (which takes the first start draw)
        self.throttle = 0
        self.steps = 0
        self.silent = False
        self.sim_ns = 0
        self.pub_joints = self.create_publisher(JointState, "joint_states", QOS)
        self.pub_clock = self.create_publisher(Clock, "/clock", QOS)
        self.create_subscription(Twist, "cmd_vel", self.on_cmd, QOS)
        self.create_service(Empty, "reset_simulation", self.on_reset)
        if self.mode == "free":
            self.create_timer(self.dt / speed, self.physics_step)
        self.publish()
        # This process takes seconds to import and load its kernels: its log says when it is up.
        self.get_logger().info(f"standin_robot ready: {self.mode}, dt {self.dt:g} s")

    def publish(self) -> None:
        stamp = Time(sec=self.sim_ns // 10**9, nanosec=self.sim_ns % 10**9)
        self.pub_clock.publish(Clock(clock=stamp))
        if self.silent:
            return
        msg = JointState(name=["car"], position=[float(self.x[0])], velocity=[float(self.x[1])],
                         effort=[float(self.throttle)])
        msg.header.stamp = stamp
        self.pub_joints.publish(msg)

    def physics_step(self) -> None:
        step(self.x, self.throttle + 1, self.params, self.rng)
        self.steps += 1
        self.sim_ns += int(round(self.dt * 1e9))
        if self.steps == self.silent_step:
            self.silent = True
            self.get_logger().info(f"physics step {self.steps}: joint_states goes silent until the next reset")
        self.publish()

    def on_cmd(self, msg: Twist) -> None:
        self.throttle = int(min(max(round(msg.linear.x), -1), 1))
        if self.mode == "stepped":
            self.physics_step()

    def on_reset(self, request: Empty.Request, response: Empty.Response) -> Empty.Response:
        reset(self.x, self.params, self.rng)
        self.throttle = 0
        self.silent = False
        self.publish()
        self.get_logger().debug(f"reset: x = {self.x[0]:.4f}, v = {self.x[1]:.4f}")
        return response


def main(argv: list[str]) -> int:
    context = rclpy.Context()
    rclpy.init(args=argv, context=context, signal_handler_options=SignalHandlerOptions.ALL)
    node = None
    try:
        try:
            node = StandInRobot(context)
        except ValueError as exc:
            print(f"standin_robot: {exc}", file=sys.stderr)
            return 2
        # The events executor: the stand-in must not be the slow hop of a lock-step round trip
        # (measured through check-plant: 95 steps/s with single-threaded executors, 509 with these).
        # It spins in slices: its spin() without a timeout was seen never to run a callback.
        executor = EventsExecutor(context=context)
        executor.add_node(node)
        never = Future()
        try:
            while context.ok():
                executor.spin_until_future_complete(never, timeout_sec=0.1)
        except (ExternalShutdownException, KeyboardInterrupt):
            pass
        except RuntimeError:
            if context.ok():  # a signal's shutdown racing a wait set (see foreign_plant.py)
                raise
        return 0
    finally:
        if node is not None:
            node.destroy_node()
        context.try_shutdown()


if __name__ == "__main__":
    sys.exit(main(sys.argv))
