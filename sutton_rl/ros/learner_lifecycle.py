"""The managed learner: the learner node as an rclpy lifecycle node (``-p managed:=true``).

It comes up **unconfigured**, its parameters already declared and checked (a bad value is
refused at start-up with exit 2, as for the plain learner), its topics and services there,
no run.  The transitions (``ros2 lifecycle set /ns/learner configure``, or a launch
system's lifecycle manager, through the node's ``~/change_state`` service):

* **configure** builds the run's tables from the current parameters (``weights_in``
  loaded) and looks for the plant (found or not, said in one line: the first reset waits
  for it either way); a parameter that cannot build a run fails the transition, with the
  reason, and the node stays unconfigured;
* **activate** resumes a paused run, or else starts one when ``autostart`` is true (else
  ``start_run`` starts it); ``start_run`` is refused, with the state, unless active;
* **deactivate** pauses the run between steps (:meth:`ManagedLearnerNode.pause`): a lock-step
  plant waits, and the run goes on on activate exactly as if never paused (same trials, same
  seed).  A real-time plant does not wait: it applies its latest action until
  ``action_timeout``, then its ``safe_action``, and keeps stepping; those steps are nobody's,
  so on activate the trial in progress ends as aborted and the run goes on with the next;
* **cleanup** ends a paused run as ``stop_run`` does (the trial in progress reported as
  aborted, the weights published and ``weights_out`` saved) and frees the tables;
* **shutdown** (from any state) ends a run in progress the same way, which saves
  ``weights_out``, and the program exits with status 0.

SIGINT and SIGTERM end it in every state as they end the plain learner.
"""

from __future__ import annotations

import math
import time

from lifecycle_msgs.msg import State
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn

from sutton_rl.core.config import ConfigError
from sutton_rl.learner import Learner, learner_config
from sutton_rl.ros.learner import LearnerNode, Phase
from sutton_rl.ros.learner_params import parameter_values


class ManagedLearnerNode(LearnerNode, LifecycleNode):
    """:class:`~sutton_rl.ros.learner.LearnerNode` driven through lifecycle states (see the module docstring)."""

    MANAGED = True

    def __init__(self, **kw) -> None:
        self._prepared: Learner | None = None
        self.active = False
        super().__init__(**kw)

    def lifecycle_state(self) -> str:
        """The current lifecycle state's label (``unconfigured``, ``inactive``, ``active``, ...)."""
        return str(self._state_machine.current_state[1])

    # -- transitions ------------------------------------------------------------------
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        try:
            self.config = learner_config(parameter_values(self))
            self._prepared = Learner(self.config)
        except (ConfigError, OSError, ValueError) as exc:
            self.get_logger().error(f"configure failed: {exc}")
            return TransitionCallbackReturn.FAILURE
        w = self._prepared.weights()
        found = "found" if self._plant_found() else "not found yet (the first reset waits for it)"
        self.get_logger().info(f"configured: {self.config.task.name}, tables {w.shape[0]} x {w.shape[1]} "
                               f"({w.nbytes} bytes); plant {found}")
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.active = True
        if self.phase is not Phase.IDLE:
            self.get_logger().info("activated: the run goes on")
            self.resume()
        elif self.get_parameter("autostart").value:
            ok, why = self.start_run()
            if not ok:
                self.get_logger().warning(f"activated, but no run started: {why}")
        else:
            self.get_logger().info("activated: call start_run to start a run")
        return TransitionCallbackReturn.SUCCESS

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.active = False
        if self.phase is not Phase.IDLE:
            self.pause()
            self.get_logger().info(f"deactivated: run {self.config.run} paused between steps")
        return TransitionCallbackReturn.SUCCESS

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._end_run("cleanup")
        self._prepared = None
        self.learner = None
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.active = False
        self._end_run("shutdown")
        self.finished = True  # the program exits (run_node's ``done``)
        return TransitionCallbackReturn.SUCCESS

    def on_error(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._end_run("error")
        return TransitionCallbackReturn.SUCCESS

    def _end_run(self, why: str) -> None:
        if self.phase is not Phase.IDLE and self.learner is not None:
            self.paused = False  # stop_run reports the trial in progress; nothing is held any more
            self.get_logger().info(f"{why}: run {self.config.run} stopped")
            self.stop_run()

    # -- run control ------------------------------------------------------------------
    def pause(self) -> None:
        """Hold the run between steps: the next step's decision waits for :meth:`resume`.

        Lock-step, the plant waits and the run goes on as if never paused.  A plant that
        steps on meanwhile (real time) makes the trial in progress end as aborted on resume.
        """
        self.paused = True

    def resume(self) -> None:
        """Go on after :meth:`pause`: the held step is decided now (or the trial ends, see there)."""
        if not self.paused:
            return
        self.paused = False
        self._since = self._sent_at = self._lease_at = time.monotonic()
        learner = self.learner
        if self._moved_on and learner is not None and learner.plant_trial is not None:
            self._moved_on = self._held = False
            self._cancel_reset()
            rec = learner.abort() if learner.in_trial else learner.abort_unstarted()
            self._expected = None
            self.get_logger().warning(f"the plant stepped on while this learner was inactive (a real-time plant): "
                                      f"trial {rec.trial} aborted after {rec.steps} steps")
            self._publish_trial(rec)
            if learner.done:
                self._finish_run()
            else:
                self._request_reset()
            return
        self._moved_on = False
        if self._held:
            self._held = False
            self._step()
        elif self.phase is Phase.WAIT_PLANT:
            self._retry_at = -math.inf

    def start_run(self) -> tuple[bool, str]:
        """Start a run (only while active); ``(ok, message)``."""
        if not self.active:
            return False, (f"the learner is managed and {self.lifecycle_state()}: start_run needs it active "
                           f"(ros2 lifecycle set {self.get_fully_qualified_name()} activate)")
        return super().start_run()

    def _new_learner(self) -> Learner:
        prepared, self._prepared = self._prepared, None
        if prepared is not None and prepared.cfg == self.config:
            return prepared
        return super()._new_learner()


#: The primary states a managed learner reports (``lifecycle_msgs/msg/State`` ids), for tests and tools.
PRIMARY_STATES = {State.PRIMARY_STATE_UNCONFIGURED: "unconfigured", State.PRIMARY_STATE_INACTIVE: "inactive",
                  State.PRIMARY_STATE_ACTIVE: "active", State.PRIMARY_STATE_FINALIZED: "finalized"}
