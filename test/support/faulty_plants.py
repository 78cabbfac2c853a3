"""Our plant node with one injected fault of the environment, for the fault-injection tests.

:class:`FaultyPlant` is :class:`sutton_rl.ros.plant.PlantNode` (same name, topics, parameters
and streams: a sweep reseeds it like any plant node) plus parameters that inject a fault
once, counted over the process's life (reseeds included):

* ``delay_reset`` = n, ``delay_s`` = s: the n-th ``reset`` call (0-based) is answered only
  after s seconds (the service callback blocks, as a slow plant's would), so a learner with
  a shorter ``plant_timeout`` gives up on it and calls again;
* ``lose_action`` = n: the n-th action the plant would step on is lost (dropped unseen,
  as a message pushed out of a full queue is);
* ``lose_reply`` = n: the reply (reward and state) of the n-th step is not published.

-1 (the default) injects nothing.  Run it as a process like ``sutton-rl plant``::

    python test/support/faulty_plants.py --ros-args -p task:=mountain_car -p delay_reset:=2 -r __ns:=/f0
"""

from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from rcl_interfaces.msg import ParameterDescriptor  # noqa: E402

from sutton_rl.ros.plant import PlantNode  # noqa: E402

FAULTS = ("delay_reset", "lose_action", "lose_reply")


class FaultyPlant(PlantNode):
    """A plant node that injects the faults of its parameters once each (see the module docstring)."""

    def __init__(self, node_name: str = "plant", **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)
        self.fault = {name: self.declare_parameter(name, -1, ParameterDescriptor(
            description=f"inject the fault '{name}' at this call/step (-1: never)", read_only=True)).value
            for name in FAULTS}
        self.delay_s = self.declare_parameter("delay_s", 1.2, ParameterDescriptor(read_only=True)).value
        self.counts = dict.fromkeys(FAULTS, 0)
        self.injected: list[str] = []

    def _due(self, name: str) -> bool:
        n = self.counts[name]
        self.counts[name] = n + 1
        if n == self.fault[name]:
            self.injected.append(name)
            return True
        return False

    def _on_reset(self, request, response):
        if self._due("delay_reset"):
            self.get_logger().warning(f"fault: reset call {self.fault['delay_reset']} answered after {self.delay_s} s")
            time.sleep(self.delay_s)
        return super()._on_reset(request, response)

    def _on_action_lockstep(self, raw: bytes) -> None:
        data = self._action_of(raw)
        if data is None or self._core.accept_lockstep(*data) is not None:
            return super()._on_action_lockstep(raw)  # dropped or a duplicate: as the plant does
        if self._due("lose_action"):
            self.get_logger().warning(f"fault: action {list(data)} lost")
            return None
        if self._due("lose_reply"):
            self.get_logger().warning(f"fault: the reply to action {list(data)} is not published")
            self._core.advance(data[2])
            return None
        return super()._on_action_lockstep(raw)


def main(argv: list[str] | None = None) -> int:
    """Run a :class:`FaultyPlant` until a signal (``sutton-rl plant``'s lifecycle)."""
    from rclpy.exceptions import ParameterException
    from rclpy.experimental import EventsExecutor

    from sutton_rl.ros.main import run_node, spin_slice

    args = list(sys.argv[1:] if argv is None else argv)
    return run_node("faulty_plant", args, lambda ctx: FaultyPlant(context=ctx), EventsExecutor, spin=spin_slice,
                    errors=(ValueError, ParameterException))


if __name__ == "__main__":
    sys.exit(main())
