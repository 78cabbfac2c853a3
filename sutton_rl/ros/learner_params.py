"""The learner node's ROS parameters: declared with descriptors, read back as one config.

:data:`sutton_rl.learner.PARAMETER_DOCS` are the learning parameters (their defaults from
``config_file``/``variant``, which are fixed at start-up); :data:`NODE_OPTIONS` are the
node's own (``autostart``, ``exit_on_done``, the sweep manager's ``lease_timeout``,
``instance`` and ``replaced_writers``).  A value a descriptor refuses is one line, exit 2
(:func:`sutton_rl.ros.params.declare`).
"""

from __future__ import annotations

from typing import Any

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.node import Node

from sutton_rl.core.config import DELTA_Q_MODES, VALUE_CONVENTIONS
from sutton_rl.experiment import resolve_config
from sutton_rl.learner import (
    OUT_OF_BOUNDS_MODES,
    PARAMETER_DOCS,
    LearnerConfig,
    default_experiment,
    learner_config,
    parameter_defaults,
)
from sutton_rl.ros.params import declare

_BIG = 2**62

#: Ranges of the numeric parameters: (low, high) for the descriptor.  The config
#: dataclasses check the finer rules (alpha > 0, plant_timeout > 0) with a clear message.
RANGES: dict[str, tuple[float, float]] = {
    "alpha": (0.0, 100.0),
    "lambda": (0.0, 1.0),
    "gamma": (0.0, 1.0),
    "epsilon": (0.0, 1.0),
    "q0": (-1e9, 1e9),
    "hash_size": (0, _BIG),
    "seed": (0, _BIG),
    "run": (0, _BIG),
    "trials": (0, _BIG),
    "max_steps": (0, _BIG),
    "plant_timeout": (0.0, 3600.0),
    "snapshot_every": (0, _BIG),
    "reward_limit": (0.0, 1e300),
}
#: The node's own parameters: name -> (default, description).
NODE_OPTIONS: dict[str, tuple[Any, str]] = {
    "autostart": (True, "start a run as soon as a plant answers (false: wait for start_run)"),
    "managed": (False, "read-only: a lifecycle node that comes up unconfigured (configure builds the tables, "
                       "activate starts or resumes the run, deactivate pauses it between steps)"),
    "exit_on_done": (False, "exit the process when the run is over"),
    "lease_timeout": (0.0, "stop the run when nothing came on the lease topic for this many seconds (a sweep "
                           "manager's heartbeat; 0: no lease)"),
    "instance": ("", "read-only label a sweep manager gives a learner it starts, to tell it from another learner "
                     "in the same namespace ('': none)"),
    "allow_other_learners": (False, "an expert's override: run even when another learner serves start_run in "
                                    "this namespace (both would reset and step one plant)"),
    "replaced_writers": ("", "a sweep manager's, for one run: the state writers (endpoint ids in hex, comma-separated) "
                             "of the plant it replaced before the run; the run's first reset waits until another "
                             "state writer is seen ('': none; cleared after the run)"),
}


#: Ranges with an open end, which a descriptor cannot say: what is really allowed, in words
#: (:func:`sutton_rl.ros.params.allowed` says this instead of the descriptor's closed range).
OPEN_RANGES: dict[str, str] = {
    "alpha": "in (0, 100]",
    "gamma": "in (0, 1]",
    "plant_timeout": "in (0, 3600]",
    "reward_limit": "in (0, 1e+300]",
}


def descriptor(name: str, value: object, description: str, read_only: bool = False) -> ParameterDescriptor:
    """The descriptor of learning parameter ``name`` (its range or choices, from :data:`RANGES`)."""
    d = ParameterDescriptor(description=description, read_only=read_only)
    if name in OPEN_RANGES:
        d.additional_constraints = OPEN_RANGES[name]
    if name in RANGES:
        low, high = RANGES[name]
        if isinstance(value, float):
            d.floating_point_range = [FloatingPointRange(from_value=float(low), to_value=float(high), step=0.0)]
        else:
            d.integer_range = [IntegerRange(from_value=int(low), to_value=int(high), step=0)]
    if name == "trace":
        d.additional_constraints = "one of accumulate, replace, true_online"
    if name == "out_of_bounds":
        d.additional_constraints = "one of " + ", ".join(OUT_OF_BOUNDS_MODES)
    if name in ("value", "delta_q"):
        d.additional_constraints = "one of " + ", ".join(VALUE_CONVENTIONS if name == "value" else DELTA_Q_MODES)
    return d


def declare_parameters(node: Node) -> LearnerConfig:
    """Declare every learner parameter on ``node``; the start-up config (``ConfigError``: refused)."""
    declare(node, "config_file", "", ParameterDescriptor(
        description="task YAML giving the defaults: a path, or a bare name such as mountain_car.yaml found in "
                    "the installed share/sutton_rl/config", read_only=True))
    declare(node, "variant", "", ParameterDescriptor(description="variant of config_file (e.g. figure6)",
                                                     read_only=True))
    cfile = node.get_parameter("config_file").value
    variant = node.get_parameter("variant").value
    # A bare name or config/<name> is found in the installed share/sutton_rl/config too.
    path = str(resolve_config(cfile)) if cfile else ""
    defaults = parameter_defaults(default_experiment(path, variant))  # ConfigError: bad file
    # declare(): a value its descriptor refuses (lambda:=2.0, seed:=-5, alpha:=nan) is one line, exit 2.
    for name, doc in PARAMETER_DOCS.items():
        value = defaults[name]
        declare(node, name, value, descriptor(name, value, doc))
    for name, (value, doc) in NODE_OPTIONS.items():
        d = ParameterDescriptor(description=doc)
        if name == "lease_timeout":
            d.floating_point_range = [FloatingPointRange(from_value=0.0, to_value=3600.0, step=0.0)]
        if name in ("instance", "managed"):
            d.read_only = True
        declare(node, name, value, d)
    return learner_config(parameter_values(node))  # start-up check: raises ConfigError


def parameter_values(node: Node, changes: Any = ()) -> dict[str, Any]:
    """The learning parameters' current values on ``node``, with ``changes`` (Parameters) applied."""
    values = {name: node.get_parameter(name).value for name in PARAMETER_DOCS}
    for p in changes:
        values[p.name] = p.value
    return values


def help_text(prog: str) -> str:
    """The learner program's ``--help``: usage and every parameter."""
    lines = [
        f"usage: {prog} [--ros-args -p name:=value ... | --params-file FILE]",
        "       ros2 run sutton_rl learner [--ros-args ...]",
        "",
        "Tile-coding Sarsa(lambda) learner node (topics: docs/TOPICS.md). Parameters:",
        "  config_file      task YAML giving the defaults: an absolute path, a path from the working",
        "                   directory, or a bare name (mountain_car.yaml) in the installed share/sutton_rl/config",
        "  variant          variant of config_file (e.g. figure6)",
    ]
    lines += [f"  {name:<16} {doc}" for name, doc in PARAMETER_DOCS.items()]
    lines += [f"  {name:<16} {doc} (default {str(v).lower()})" for name, (v, doc) in NODE_OPTIONS.items()]
    return "\n".join(lines)
