"""The plant host node program: a plant the sweep manager rebuilds, in the same process, per run.

``sutton-rl plant_host --ros-args -r __ns:=/w0`` (or ``ros2 run sutton_rl plant_host``, or
``python -m sutton_rl.ros.plant_host``) runs a :class:`PlantHost`: a small node,
``<ns>/plant_host``, that holds an unchanged :class:`sutton_rl.ros.plant.PlantNode`
(``<ns>/plant``) and builds a fresh one whenever its parameters ``task``, ``seed``,
``plant`` (dynamics overrides, JSON) or ``generation`` are set; it announces each new plant
on the latched topic ``<ns>/plant_host/ready`` (``std_msgs/String``, JSON ``{generation,
task, seed, plant, ok, error}``).  A new plant in a running process takes ~10 ms; a new
plant process ~1.5 s.  Graph mode of the sweep (:mod:`sutton_rl.ros.graph_backend`) uses it
to start each run's plant streams and trial count from the run seed.
"""

from __future__ import annotations

import json
import sys
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from typing import Any

from rcl_interfaces.msg import IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.exceptions import ParameterException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.task import Future
from std_msgs.msg import String

from sutton_rl.plant import SEED_LIMIT, PlantNodeConfig
from sutton_rl.ros.main import TEARDOWN_TIMEOUT_S, run_node
from sutton_rl.ros.params import check_command_line, declare
from sutton_rl.ros.plant import PlantNode
from sutton_rl.ros.qos import LATCHED_QOS
from sutton_rl_env.registry import PLANTS

HOST_NODE = "plant_host"
HOST_PROG = "sutton-rl plant_host"


@dataclass(frozen=True)
class HostSpec:
    """What the plant host builds its plant from: task, seed, dynamics overrides, generation.

    ``overrides`` are ``plant.<field>`` parameters of the plant node (scalar fields of the
    task's plant config); they are coerced to the field's type (an int for a float field).
    """

    task: str = "mountain_car"
    seed: int = 0
    overrides: Mapping[str, Any] = field(default_factory=dict)
    generation: int = 0

    def __post_init__(self) -> None:
        if self.task not in PLANTS:
            raise ValueError(f"task = {self.task!r} is not allowed; allowed: one of {sorted(PLANTS)}")
        if not isinstance(self.generation, int) or self.generation < 0:
            raise ValueError(f"generation = {self.generation!r} is not allowed; allowed: an integer >= 0")
        if not isinstance(self.overrides, Mapping):
            raise ValueError(f"plant = {self.overrides!r} is not allowed; allowed: a JSON object of overrides")
        defaults = {f.name: f.default for f in fields(PLANTS[self.task].config_cls)}
        coerced: dict[str, Any] = {}
        for name, value in self.overrides.items():
            default = defaults.get(name)
            if name not in defaults or isinstance(default, bool) or not isinstance(default, (int, float, str)):
                scalars = sorted(k for k, v in defaults.items()
                                 if isinstance(v, (int, float, str)) and not isinstance(v, bool))
                raise ValueError(f"plant.{name} = {value!r} is not allowed; allowed: a scalar field of "
                                 f"{PLANTS[self.task].config_cls.__name__} ({', '.join(scalars)})")
            try:
                coerced[name] = type(default)(value)
            except (TypeError, ValueError):
                raise ValueError(f"plant.{name} = {value!r} is not allowed; allowed: a {type(default).__name__}") \
                    from None
        object.__setattr__(self, "overrides", coerced)
        # The plant node's own checks (seed range, override values), now and not mid-sweep.
        PlantNodeConfig(task=self.task, seed=self.seed, plant=coerced)

    def parameters(self) -> list[Parameter]:
        """The plant node's parameter overrides for this spec (lock-step mode)."""
        out = [Parameter("task", value=self.task), Parameter("seed", value=int(self.seed)),
               Parameter("mode", value="lockstep")]
        out += [Parameter(f"plant.{k}", value=v) for k, v in self.overrides.items()]
        return out


class PlantHost(Node):
    """``<ns>/plant_host``: holds a :class:`PlantNode` and rebuilds it when its parameters change.

    Parameters ``task``, ``seed``, ``plant`` (JSON object of dynamics overrides) and
    ``generation`` (bumped by the manager with every request, so it can wait for the plant
    of *its* request) are validated as a set; a successful change makes :meth:`apply`
    replace the plant (the old node is destroyed first, so the learner never sees two) and
    publish ``ready``.  The plant itself is the unchanged plant node, so its streams and
    trial counter start afresh from ``seed``.
    """

    #: For run_node's check of unknown parameters: none here, since the command line's
    #: parameters also reach the plant node built later, whose names depend on its task.
    passes_parameters_on = True

    def __init__(self, *, context: Any = None, **kwargs: Any) -> None:
        super().__init__(HOST_NODE, context=context, **kwargs)
        declare(self, "task", "mountain_car", ParameterDescriptor(
            description="the plant to simulate", additional_constraints=f"one of {', '.join(sorted(PLANTS))}"))
        declare(self, "seed", 0, ParameterDescriptor(
            description="run seed of the plant's start and noise streams (a new plant is built on change)",
            integer_range=[IntegerRange(from_value=0, to_value=SEED_LIMIT, step=1)]))
        declare(self, "plant", "{}", ParameterDescriptor(
            description="dynamics overrides as a JSON object, e.g. {\"gravity\": 0.003}"))
        declare(self, "generation", 0, ParameterDescriptor(
            description="request counter: setting it (with the others) builds a new plant",
            integer_range=[IntegerRange(from_value=0, to_value=2**62, step=1)]))
        self.spec = self._spec({})  # ValueError: a bad start-up parameter
        self.add_on_set_parameters_callback(self._check)
        self.add_post_set_parameters_callback(self._changed)
        self._ready = self.create_publisher(String, "~/ready", LATCHED_QOS)
        self.plant: PlantNode | None = None
        self.wake: Future = Future()
        self._pending = True  # the first plant is built by the first apply()

    def _spec(self, changes: Mapping[str, Any]) -> HostSpec:
        v = {n: self.get_parameter(n).value for n in ("task", "seed", "plant", "generation")}
        v.update(changes)
        try:
            overrides = json.loads(v["plant"]) if v["plant"].strip() else {}
        except json.JSONDecodeError as exc:
            raise ValueError(f"plant = {v['plant']!r} is not allowed; allowed: a JSON object ({exc})") from None
        return HostSpec(task=v["task"], seed=v["seed"], overrides=overrides, generation=v["generation"])

    def _check(self, params: list[Parameter]) -> SetParametersResult:
        try:
            self._spec({p.name: p.value for p in params})
        except ValueError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    def _changed(self, params: list[Parameter]) -> None:
        self.spec = self._spec({})
        self._pending = True
        if not self.wake.done():
            self.wake.set_result(True)  # ends the main loop's spin slice: apply() runs next

    def apply(self, executor: Any) -> None:
        """Build the plant of the current parameters if they changed; announce it on ``ready``."""
        if not self._pending:
            return
        self._pending = False
        self.wake = Future()
        spec = self.spec
        if self.plant is not None:
            executor.remove_node(self.plant)
            self.plant.destroy_node()
            self.plant = None
        report: dict[str, Any] = {"generation": spec.generation, "task": spec.task, "seed": spec.seed,
                                  "plant": dict(spec.overrides), "ok": True, "error": ""}
        try:
            self.plant = PlantNode(context=self.context, parameter_overrides=spec.parameters())
            executor.add_node(self.plant)
        except (ValueError, ParameterException) as exc:
            self.get_logger().error(f"cannot build the plant for generation {spec.generation}: {exc}")
            report.update(ok=False, error=str(exc))
        self._ready.publish(String(data=json.dumps(report)))

    def destroy_node(self) -> None:
        if self.plant is not None:
            self.plant.destroy_node()
            self.plant = None
        super().destroy_node()


def plant_host_main(argv: list[str] | None = None) -> int:
    """``sutton-rl plant_host [--ros-args ...]``: run a :class:`PlantHost` until a signal."""
    args = list(sys.argv[1:] if argv is None else argv)
    refused = check_command_line(HOST_PROG, args, (
        f"usage: {HOST_PROG} [--ros-args -r __ns:=/w0 -p task:=... -p seed:=...]\n"
        "A plant node that the sweep manager reseeds per run (parameters task, seed, plant, generation)."))
    if refused is not None:
        return refused
    from rclpy.experimental import EventsExecutor

    def spin(host: PlantHost, executor: Any, timeout: float) -> None:
        host.apply(executor)
        # A parameter change completes host.wake and ends the slice at once, so the new
        # plant is built without waiting for the slice's end.
        executor.spin_until_future_complete(host.wake, timeout_sec=timeout)

    return run_node(HOST_PROG, args, lambda ctx: PlantHost(context=ctx), EventsExecutor, spin=spin,
                    errors=(ValueError, ParameterException), teardown_timeout=TEARDOWN_TIMEOUT_S)


main = plant_host_main


if __name__ == "__main__":
    sys.exit(plant_host_main())
