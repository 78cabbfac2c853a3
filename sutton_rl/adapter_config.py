"""The topic adapter's configuration: one YAML file, validated once into frozen dataclasses.

The adapter (:mod:`sutton_rl.ros.adapter`, docs/ROBOTS.md) turns a robot's or a simulator's
own topics into a contract plant. Its file says which topics it reads and writes and how the
fields of their messages make the observation and the action::

    mode: lockstep                  # or realtime (rate_hz by the ROS clock)
    topics:
      joint_states: {type: sensor_msgs/msg/JointState, max_age: 1.0}
      cmd_vel: {type: geometry_msgs/msg/Twist}
    observation: [joint_states.position[0], joint_states.velocity[0]]
    action:
      cmd_vel.linear.x: [-1.0, 0.0, 1.0]      # one value per discrete action
    reward: {per_step: -1.0}                  # or {function: package.module:function}
    goal: {low: [0.5, -.inf], high: [.inf, .inf]}
    reset: {service: reset_simulation, type: std_srvs/srv/Empty}

No ROS here: a message path is resolved over the fields of the message types, which a
``fields_of(type) -> {field: type}`` function supplies (the node's looks the classes up with
importlib and asks ``get_fields_and_field_types()``; a test passes a dict). Every refusal is
one line naming the key, the value and what is allowed, with the closest field name for a
path that does not exist in its type.
"""

from __future__ import annotations

import difflib
import importlib
import math
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from sutton_rl.core.config import ConfigError
from sutton_rl.plant import ACTION_TIMEOUT_RANGE, MAX_STEPS_LIMIT, MODES, RATE_HZ_RANGE
from sutton_rl.yamlfile import load_yaml

#: ``fields_of(type)``: the fields of an installed message type (``{name: type string}``,
#: as ``get_fields_and_field_types()`` gives them), or None when the type is not installed.
FieldsOf = Callable[[str], "Mapping[str, str] | None"]

#: Leaf types a number can be read from or written to.
NUMERIC = frozenset({"float", "double", "int8", "uint8", "int16", "uint16", "int32", "uint32", "int64",
                     "uint64", "boolean", "byte", "octet", "char"})
INTEGER = NUMERIC - {"float", "double", "boolean"}
KEYS = frozenset({"description", "mode", "rate_hz", "action_timeout", "safe_action", "max_steps", "plant_timeout",
                  "topics", "observation", "action", "reward", "goal", "bounds", "reset"})
TOPIC_KEYS = frozenset({"type", "name", "max_age", "reliability"})
RELIABILITIES = ("reliable", "best_effort")
PLANT_TIMEOUT_RANGE = (0.01, 3600.0)
_SEGMENT = re.compile(r"([A-Za-z_][A-Za-z0-9_]*)(?:\[(\d+)\])?$")
_TYPE = re.compile(r"([A-Za-z_][A-Za-z0-9_]*)/(?:(msg|srv)/)?([A-Za-z_][A-Za-z0-9_]*)$")
_ARRAY = re.compile(r"(?:sequence<(.+?)(?:, ?\d+)?>|(.+?)\[(\d*)\]|(.+?)\[<=\d+\])$")


def _fail(key: str, value: object, allowed: str) -> ConfigError:
    return ConfigError(f"{key} = {value!r} is invalid: {allowed}")


def type_name(text: object, key: str, kind: str = "msg") -> str:
    """``pkg/msg/Name`` of ``pkg/msg/Name`` or ``pkg/Name`` (``kind`` ``srv`` for a service)."""
    m = _TYPE.match(text) if isinstance(text, str) else None
    if m is None or (m.group(2) or kind) != kind:
        raise _fail(key, text, f"a {'message' if kind == 'msg' else 'service'} type such as "
                    + ("sensor_msgs/msg/JointState" if kind == "msg" else "std_srvs/srv/Empty"))
    return f"{m.group(1)}/{kind}/{m.group(3)}"


def element_type(type_str: str) -> tuple[str, int | None] | None:
    """``(element type, fixed length or None)`` of an array/sequence field type; None for a scalar."""
    m = _ARRAY.match(type_str)
    if m is None:
        return None
    if m.group(1) is not None:
        return m.group(1), None
    if m.group(2) is not None:
        return m.group(2), int(m.group(3)) if m.group(3) else None
    return m.group(4), None


@dataclass(frozen=True)
class FieldPath:
    """A field of a topic's messages: ``topic.a.b[2]`` resolved against the type.

    ``segments``: ``(attribute, index or None)`` from the message down; ``leaf``: the
    primitive type of the number at the end (``double``, ``int32``, ...).
    """

    text: str
    topic: str
    segments: tuple[tuple[str, int | None], ...]
    leaf: str


def resolve_path(text: object, key: str, topics: Mapping[str, TopicSpec], fields_of: FieldsOf) -> FieldPath:
    """``topic.field.path[i]`` resolved to a :class:`FieldPath` whose leaf is a number; else one-line ConfigError."""
    if not isinstance(text, str) or "." not in text:
        raise _fail(key, text, "topic.field (e.g. joint_states.position[0]), topic one of the keys of topics")
    alias, _, rest = text.partition(".")
    if alias not in topics:
        close = difflib.get_close_matches(alias, list(topics), n=1)
        hint = f" (did you mean {close[0]}?)" if close else ""
        raise _fail(key, text, f"its topic {alias!r} is not in topics{hint}; topics: {', '.join(topics) or 'none'}")
    current = topics[alias].type
    segments: list[tuple[str, int | None]] = []
    where, leaf = alias, ""
    for part in rest.split("."):
        m = _SEGMENT.match(part)
        if m is None:
            raise _fail(key, text, f"{part!r} is not a field name (name or name[index])")
        name, index = m.group(1), None if m.group(2) is None else int(m.group(2))
        if current is None:
            raise _fail(key, text, f"{where} is a {leaf}, which has no fields")
        fields = fields_of(_full(current))
        if fields is None:
            raise _fail(key, text, f"{_full(current)} is not installed")
        if name not in fields:
            close = difflib.get_close_matches(name, list(fields), n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise _fail(key, text, f"{_full(current)} has no field {name!r}{hint}; its fields: {', '.join(fields)}")
        ftype = fields[name]
        where = f"{where}.{name}"
        array = element_type(ftype)
        if index is not None:
            if array is None:
                raise _fail(key, text, f"{name!r} is a {ftype}, not an array: no [{index}]")
            if array[1] is not None and index >= array[1]:
                raise _fail(key, text, f"{name!r} is a {ftype}: an index in [0, {array[1] - 1}]")
            ftype = array[0]
        elif array is not None:
            raise _fail(key, text, f"{name!r} is a {ftype}: index it, e.g. {name}[0]")
        segments.append((name, index))
        current = None if ftype in NUMERIC or "/" not in ftype else ftype
        leaf = ftype
    if current is not None or leaf not in NUMERIC:
        raise _fail(key, text, f"it ends at a {leaf}, not a number (one of {', '.join(sorted(NUMERIC))})")
    return FieldPath(text, alias, tuple(segments), leaf)


def _full(t: str) -> str:
    """``pkg/msg/Name`` of a field type ``pkg/Name`` (as ``get_fields_and_field_types`` writes them)."""
    pkg, _, name = t.partition("/")
    return t if name.startswith(("msg/", "srv/")) else f"{pkg}/msg/{name}"


@dataclass(frozen=True)
class TopicSpec:
    """A robot topic: its name on the graph, message type, how old its data may be, QoS reliability."""

    alias: str
    name: str
    type: str
    max_age: float = math.inf
    reliability: str = "reliable"


@dataclass(frozen=True)
class Region:
    """A box on the observation: ``low[i] <= x[i] <= high[i]`` for every ``i``."""

    low: tuple[float, ...]
    high: tuple[float, ...]

    def contains(self, x: Sequence[float]) -> bool:
        """Whether ``x`` is inside the box (its edges included)."""
        return all(lo <= v <= hi for lo, v, hi in zip(self.low, x, self.high))


@dataclass(frozen=True)
class Reward:
    """The reward: ``per_step`` every step, or ``function(obs, action, step)`` (``package.module:function``).

    The function gets the new observation (a tuple of floats), the applied action index and
    the step reached, and returns the reward, or ``(reward, terminated)``.
    """

    per_step: float = -1.0
    function: str = ""
    call: Callable[..., Any] | None = field(default=None, compare=False, repr=False)


@dataclass(frozen=True)
class ResetSpec:
    """The robot's reset service (its request must have no fields: ``std_srvs/srv/Empty`` or ``Trigger``)."""

    service: str
    type: str


@dataclass(frozen=True)
class AdapterConfig:
    """The whole adapter file, validated (see the module docstring)."""

    topics: Mapping[str, TopicSpec]
    observation: tuple[FieldPath, ...]
    action: tuple[tuple[FieldPath, tuple[float, ...]], ...]
    reward: Reward
    goal: Region | None = None
    bounds: Region | None = None
    reset: ResetSpec | None = None
    mode: str = "realtime"
    rate_hz: float = 10.0
    action_timeout: float = 0.5
    safe_action: int = 0
    max_steps: int = 0
    plant_timeout: float = 2.0
    seed: int = 0  # the contract's run seed: a robot has no streams to restart
    source: str = ""

    @property
    def n_actions(self) -> int:
        """The number of discrete actions (values per action field)."""
        return len(self.action[0][1])

    @property
    def obs_dim(self) -> int:
        """The number of observation values."""
        return len(self.observation)

    @property
    def command_topics(self) -> tuple[str, ...]:
        """The aliases of the topics the action is written to, in order of first use."""
        return tuple(dict.fromkeys(p.topic for p, _ in self.action))

    @property
    def observed_topics(self) -> tuple[str, ...]:
        """The aliases of the topics the observation is read from, in order of first use."""
        return tuple(dict.fromkeys(p.topic for p in self.observation))


def _real(key: str, value: object, low: float, high: float) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not low <= value <= high:
        raise _fail(key, value, f"a number in [{low:g}, {high:g}]")
    return float(value)


def _int(key: str, value: object, low: int, high: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= high:
        raise _fail(key, value, f"an integer in [{low}, {high}]")
    return value


def _mapping(key: str, value: object, allowed: frozenset[str]) -> Mapping[str, Any]:
    if not isinstance(value, Mapping):
        raise _fail(key, value, f"a mapping with keys {', '.join(sorted(allowed))}")
    for k in value:
        if k not in allowed:
            close = difflib.get_close_matches(str(k), list(allowed), n=1)
            hint = f" (did you mean {close[0]}?)" if close else ""
            raise ConfigError(f"{key}.{k}: unknown key{hint}; allowed: {', '.join(sorted(allowed))}")
    return value


def _region(key: str, value: object, n: int) -> Region | None:
    if value is None:
        return None
    data = _mapping(key, value, frozenset({"low", "high"}))
    bounds = []
    for side, default in (("low", -math.inf), ("high", math.inf)):
        v = data.get(side, [default] * n)
        if (not isinstance(v, Sequence) or isinstance(v, str) or len(v) != n
                or any(isinstance(e, bool) or not isinstance(e, (int, float)) or math.isnan(e) for e in v)):
            raise _fail(f"{key}.{side}", v, f"a list of {n} numbers (one per observation value; .inf for none)")
        bounds.append(tuple(float(e) for e in v))
    if any(lo > hi for lo, hi in zip(*bounds)):
        raise _fail(key, dict(data), "low <= high for every observation value")
    return Region(bounds[0], bounds[1])


def load_function(text: object, key: str) -> Callable[..., Any]:
    """The callable named ``package.module:function``; one-line ConfigError if it cannot be imported."""
    if not isinstance(text, str) or not re.fullmatch(r"[A-Za-z_][\w.]*:[A-Za-z_]\w*", text):
        raise _fail(key, text, "package.module:function (a module on the Python path)")
    module_name, _, name = text.partition(":")
    try:
        module = importlib.import_module(module_name)
    except Exception as exc:  # noqa: BLE001 - a user's module may fail in any way on import
        first = str(exc).splitlines()[0] if str(exc) else ""
        raise _fail(key, text, f"cannot import {module_name} ({type(exc).__name__}: {first}); "
                    "its package must be on the Python path (PYTHONPATH, or installed)") from None
    fn = getattr(module, name, None)
    if not callable(fn):
        close = difflib.get_close_matches(name, [n for n in dir(module) if not n.startswith("_")], n=1)
        hint = f" (did you mean {close[0]}?)" if close else ""
        raise _fail(key, text, f"{module_name} has no function {name!r}{hint}")
    return fn


def _topics(raw: object) -> dict[str, TopicSpec]:
    if not isinstance(raw, Mapping) or not raw:
        raise _fail("topics", raw, "a mapping of topic keys to {type, name, max_age, reliability}")
    out = {}
    for alias, spec in raw.items():
        key = f"topics.{alias}"
        if not isinstance(alias, str) or not re.fullmatch(r"[A-Za-z_]\w*", alias):
            raise _fail("topics", alias, "topic keys are identifiers (the topic's name is `name:` if it differs)")
        spec = _mapping(key, spec, TOPIC_KEYS)
        if "type" not in spec:
            raise ConfigError(f"{key}: no type (e.g. type: sensor_msgs/msg/JointState)")
        name = spec.get("name", alias)
        if not isinstance(name, str) or not re.fullmatch(r"[~/]?[A-Za-z_][\w/]*", name):
            raise _fail(f"{key}.name", name, "a ROS topic name (relative to the namespace, or absolute with /)")
        reliability = spec.get("reliability", "reliable")
        if reliability not in RELIABILITIES:
            raise _fail(f"{key}.reliability", reliability, f"one of {', '.join(RELIABILITIES)}")
        max_age = spec.get("max_age", math.inf)
        max_age = math.inf if max_age == math.inf else _real(f"{key}.max_age", max_age, 1e-6, 3600.0)
        out[alias] = TopicSpec(alias, name, type_name(spec["type"], f"{key}.type"), max_age, reliability)
    return out


def adapter_from_dict(data: object, fields_of: FieldsOf, source: str = "") -> AdapterConfig:
    """Validate the parsed adapter file; :class:`ConfigError` (one line) on the first problem."""
    data = _mapping("adapter file", data, KEYS)
    for need in ("topics", "observation", "action"):
        if need not in data:
            raise ConfigError(f"adapter file: no {need} (docs/ROBOTS.md)")
    topics = _topics(data["topics"])
    for spec in topics.values():
        if fields_of(spec.type) is None:
            raise _fail(f"topics.{spec.alias}.type", spec.type, "an installed message type (not found; a package "
                        "of your own must be built and its install sourced: source install/setup.bash)")
    obs_raw = data["observation"]
    if not isinstance(obs_raw, Sequence) or isinstance(obs_raw, str) or not obs_raw:
        raise _fail("observation", obs_raw, "a list of topic.field paths, e.g. [joint_states.position[0]]")
    observation = tuple(resolve_path(p, f"observation[{i}]", topics, fields_of) for i, p in enumerate(obs_raw))
    act_raw = data["action"]
    if not isinstance(act_raw, Mapping) or not act_raw:
        raise _fail("action", act_raw, "a mapping of topic.field to one value per action, e.g. "
                    "{cmd_vel.linear.x: [-1.0, 0.0, 1.0]}")
    action = []
    for path, values in act_raw.items():
        ref = resolve_path(path, f"action.{path}", topics, fields_of)
        if (not isinstance(values, Sequence) or isinstance(values, str) or not values
                or any(isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) for v in values)):
            raise _fail(f"action.{path}", values, "a list of finite numbers, one per discrete action")
        if ref.leaf in INTEGER and any(float(v) != int(v) for v in values):
            raise _fail(f"action.{path}", values, f"whole numbers: the field is a {ref.leaf}")
        if any(index is not None for _, index in ref.segments[:-1]):
            raise _fail(f"action.{path}", path, "an index only on the last field (an array of numbers)")
        action.append((ref, tuple(float(v) for v in values)))
    if len({len(v) for _, v in action}) != 1:
        raise _fail("action", {p.text: list(v) for p, v in action}, "as many values in each list (one per action)")
    if set(p.topic for p, _ in action) & set(p.topic for p in observation):
        raise _fail("action", list(act_raw), "topics the adapter publishes, not ones it reads for the observation")
    reward_raw = _mapping("reward", data.get("reward", {"per_step": -1.0}), frozenset({"per_step", "function"}))
    if "function" in reward_raw:
        if "per_step" in reward_raw:
            raise ConfigError("reward: per_step or function, not both")
        reward = Reward(0.0, reward_raw["function"], load_function(reward_raw["function"], "reward.function"))
    else:
        reward = Reward(_real("reward.per_step", reward_raw.get("per_step", -1.0), -1e6, 1e6))
    n = len(observation)
    mode = data.get("mode", "realtime")
    if mode not in MODES:
        raise _fail("mode", mode, f"one of {', '.join(MODES)}")
    n_actions = len(action[0][1])
    reset_raw = data.get("reset")
    reset = None
    if reset_raw not in (None, "none"):
        r = _mapping("reset", reset_raw, frozenset({"service", "type"}))
        service = r.get("service")
        if not isinstance(service, str) or not re.fullmatch(r"[~/]?[A-Za-z_][\w/]*", service) or service == "reset":
            raise _fail("reset.service", service, "the robot's reset service name (not `reset`: that is the "
                        "adapter's own, on the contract)")
        reset = ResetSpec(service, type_name(r.get("type", "std_srvs/srv/Empty"), "reset.type", "srv"))
        req = fields_of(reset.type)
        if req is None:
            raise _fail("reset.type", reset.type, "an installed service type whose request is empty "
                        "(std_srvs/srv/Empty or std_srvs/srv/Trigger)")
        if req:
            raise _fail("reset.type", reset.type, f"a service whose request is empty (this one has "
                        f"{', '.join(req)}): std_srvs/srv/Empty or std_srvs/srv/Trigger")
    return AdapterConfig(
        topics=topics, observation=observation, action=tuple(action), reward=reward,
        goal=_region("goal", data.get("goal"), n), bounds=_region("bounds", data.get("bounds"), n), reset=reset,
        mode=mode,
        rate_hz=_real("rate_hz", data.get("rate_hz", 10.0), *RATE_HZ_RANGE),
        action_timeout=_real("action_timeout", data.get("action_timeout", 0.5), *ACTION_TIMEOUT_RANGE),
        safe_action=_int("safe_action", data.get("safe_action", 0), 0, n_actions - 1),
        max_steps=_int("max_steps", data.get("max_steps", 0), 0, MAX_STEPS_LIMIT),
        plant_timeout=_real("plant_timeout", data.get("plant_timeout", 2.0), *PLANT_TIMEOUT_RANGE),
        source=source,
    )


def load_adapter_config(path: str | Path, fields_of: FieldsOf) -> AdapterConfig:
    """Read and validate the adapter file ``path``; every refusal one line starting with the file's name."""
    try:
        return adapter_from_dict(load_yaml(path), fields_of, str(path))
    except ConfigError as exc:
        text = str(exc)
        raise ConfigError(text if text.startswith(str(path)) else f"{path}: {text}") from None
