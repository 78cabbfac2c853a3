"""Node parameters declared with descriptors, and refused in one line.

rclpy checks a value given with ``-p name:=value`` against the parameter's descriptor when
the parameter is declared, and raises its own exception: ``Invalid parameter value (2.0)
for parameter. Reason: Parameter lambda out of range Min: 0.0, Max: 1.0, value: 2.0:
lambda`` (a 20-line traceback when nothing catches it).  :func:`declare` turns that into
the project's one line naming the field, the value and what is allowed, ``lambda = 2.0 is
invalid: a number in [0, 1]``, raised as :class:`~sutton_rl.core.config.ConfigError`, on
which :func:`sutton_rl.ros.main.run_node` prints the line and exits 2.

Before any of that, :func:`check_command_line` reads a node program's command line (help,
stray arguments, malformed ROS arguments) the same way for every program, and
:func:`warn_unknown` (called by ``run_node``) names a ``-p`` the node does not have.
"""

from __future__ import annotations

import difflib
import math
import re
import sys
from collections.abc import Callable, Mapping, Sequence
from typing import Any

from rcl_interfaces.msg import ParameterDescriptor
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.node import Node
from rclpy.parameter import Parameter

from sutton_rl.core.config import ConfigError

_KINDS = {
    Parameter.Type.BOOL: "true or false",
    Parameter.Type.INTEGER: "an integer",
    Parameter.Type.DOUBLE: "a number",
    Parameter.Type.STRING: "a string",
    Parameter.Type.BYTE_ARRAY: "a list of bytes",
    Parameter.Type.BOOL_ARRAY: "a list of true/false",
    Parameter.Type.INTEGER_ARRAY: "a list of integers",
    Parameter.Type.DOUBLE_ARRAY: "a list of numbers",
    Parameter.Type.STRING_ARRAY: "a list of strings",
}


def _num(v: float) -> str:
    return f"{v:g}" if isinstance(v, float) and math.isfinite(v) and abs(v) < 1e16 else repr(v)


def allowed(default: Any, descriptor: ParameterDescriptor) -> str:
    """What a parameter declared with ``default`` and ``descriptor`` accepts, in words."""
    kind = Parameter.Type.from_parameter_value(default)
    text = _KINDS.get(kind, kind.name.lower())
    if descriptor.additional_constraints.startswith("in "):  # a range with an open end, said in words
        return f"{text} {descriptor.additional_constraints}"
    if descriptor.floating_point_range:
        r = descriptor.floating_point_range[0]
        text += f" in [{_num(r.from_value)}, {_num(r.to_value)}]"
    elif descriptor.integer_range:
        r = descriptor.integer_range[0]
        text += f" in [{r.from_value}, {r.to_value}]"
    if descriptor.additional_constraints:
        text += f" ({descriptor.additional_constraints})"
    return text


def declare(node: Node, name: str, default: Any, descriptor: ParameterDescriptor) -> Any:
    """``node.declare_parameter(name, default, descriptor).value``; a refused value: one-line ConfigError."""
    try:
        return node.declare_parameter(name, default, descriptor).value
    except (InvalidParameterValueException, InvalidParameterTypeException):
        # rclpy's exception keeps neither the value nor the rule; the value is the override
        # from the command line or a params file (read only, through rclpy's own table).
        override = getattr(node, "_parameter_overrides", {}).get(name)
        value = override.value if override is not None else "?"
        hint = ""
        if isinstance(default, float) and isinstance(value, int) and not isinstance(value, bool):
            hint = f" (write {value}.0: ROS parameters are typed, and {value} is an integer)"
        raise ConfigError(f"{name} = {value!r} is invalid: {allowed(default, descriptor)}{hint}") from None


def command_line_parameters(args: Sequence[str]) -> tuple[dict[str, str], list[str]]:
    """``-p name:=value`` parameters (last wins; a ``node:`` prefix dropped) and ``--params-file`` paths."""
    params: dict[str, str] = {}
    files: list[str] = []
    in_ros = False
    items = list(args)
    for i, a in enumerate(items):
        if a == "--ros-args":
            in_ros = True
        elif a == "--":
            in_ros = False
        elif in_ros and i + 1 < len(items) and a in ("-p", "--param"):
            name, sep, value = items[i + 1].partition(":=")
            if sep:
                params[name.rpartition(":")[2]] = value
        elif in_ros and i + 1 < len(items) and a == "--params-file":
            files.append(items[i + 1])
    return params, files


def params_file_sections(path: str) -> list[tuple[str, dict[str, Any]]]:
    """``(node pattern, ros__parameters)`` of each section of a ROS params file; ``[]`` if unreadable.

    Nested names (``plant: {gravity: ...}``) come back as ``plant.gravity``, as rcl reads them.
    """
    import yaml  # the ROS layer's own dependency (PyYAML), only for files given on a command line

    try:
        with open(path, encoding="utf-8") as fh:
            data = yaml.safe_load(fh)
    except (OSError, yaml.YAMLError, UnicodeDecodeError):
        return []

    def flat(d: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
        out: dict[str, Any] = {}
        for k, v in d.items():
            out.update(flat(v, f"{prefix}{k}.") if isinstance(v, Mapping) else {f"{prefix}{k}": v})
        return out

    sections = []
    for key, body in (data.items() if isinstance(data, Mapping) else ()):
        params = body.get("ros__parameters") if isinstance(body, Mapping) else None
        if isinstance(params, Mapping):
            sections.append((str(key), flat(params)))
    return sections


def section_applies(pattern: str, fqn: str) -> bool:
    """Whether a params file section ``pattern`` (``/**``, ``/ns/learner``, ``/**/learner``; a bare
    ``learner`` is ``/learner``) applies to the node ``fqn``, as rcl matches it (``*`` one name, ``**`` any).

    Measured against rclpy 7.1.6: for ``/ns/learner``, ``learner:`` does not apply, ``/**/learner:``,
    ``/*/learner:`` and ``/**:`` do."""
    pat = pattern if pattern.startswith("/") else "/" + pattern  # a bare name is the root namespace's
    regex = "".join(".*" if part == "**" else "[^/]*" if part == "*" else re.escape(part)
                    for part in re.split(r"(\*\*|\*)", pat))
    return re.fullmatch(regex.replace("/.*", "(/.*)?") if "**" in pat else regex, fqn) is not None


def command_line_fqn(args: Sequence[str], name: str) -> str:
    """The fully qualified name a node called ``name`` gets with the remaps ``__ns:=``/``__node:=`` in ``args``."""
    ns, items, in_ros = "/", list(args), False
    for i, a in enumerate(items):
        if a == "--ros-args":
            in_ros = True
        elif a == "--":
            in_ros = False
        elif in_ros and a in ("-r", "--remap") and i + 1 < len(items):
            key, sep, value = items[i + 1].partition(":=")
            if sep and key.rpartition(":")[2] == "__ns":
                ns = value if value.startswith("/") else "/" + value
            elif sep and key.rpartition(":")[2] == "__node":
                name = value
    return f"{ns.rstrip('/')}/{name}"


def given_flag(args: Sequence[str], name: str, fqn: str) -> bool:
    """Whether boolean parameter ``name`` is given true on the command line ``args`` of node ``fqn``."""
    value = given_parameter(args, name, fqn)
    if isinstance(value, str):
        value = value.strip().lower() in ("true", "yes", "on")
    return value is True


def given_parameter(args: Sequence[str], name: str, fqn: str) -> Any:
    """The value of parameter ``name`` on the command line ``args`` of node ``fqn``, or ``None``.

    ``-p`` wins (a string, as typed); else the last ``--params-file`` section that applies.
    """
    params, files = command_line_parameters(args)
    if name in params:
        return params[name]
    value = None
    for path in files:
        for pattern, values in params_file_sections(path):
            if name in values and section_applies(pattern, fqn):
                value = values[name]
    return value


def wildcard_only(args: Sequence[str], fqn: str) -> set[str]:
    """Parameters that reach node ``fqn`` only through a wildcard section (``/**``) of a params file.

    One file for a whole launch gives every node every section's values: the plant gets the
    learner's ``alpha``, and must not warn about it.  ``-p`` and a section that names the node
    are the user's words to this node.
    """
    params, files = command_line_parameters(args)
    wild: set[str] = set()
    named = set(params)
    for path in files:
        for pattern, values in params_file_sections(path):
            if section_applies(pattern, fqn):
                (wild if "*" in pattern else named).update(values)
    return wild - named


def unknown_overrides(node: Node, args: Sequence[str] = ()) -> list[str]:
    """Parameters given to ``node`` (``-p name:=value``, a params file) that it never declared.

    rclpy ignores such a value without a word, so a misspelt name (``-p tsk:=puddle_world``)
    silently runs the default.  Those that came only through a wildcard section of a params
    file in ``args`` (:func:`wildcard_only`) are another node's, not a mistake.
    """
    overrides = getattr(node, "_parameter_overrides", {})
    others = wildcard_only(args, node.get_fully_qualified_name()) if args else set()
    return sorted(name for name in overrides if not node.has_parameter(name) and name not in others)


def warn_unknown(node: Node, args: Sequence[str] = ()) -> list[str]:
    """Log one warning naming the parameters :func:`unknown_overrides` finds (with close matches); them."""
    unknown = unknown_overrides(node, args)
    if unknown:
        known = sorted(node._parameters)  # noqa: SLF001 - rclpy has no public list of the declared names
        hints = []
        for name in unknown:
            close = difflib.get_close_matches(name, known, n=1)
            hints.append(f"{name} (did you mean {close[0]}?)" if close else name)
        node.get_logger().warning(f"ignoring parameters this node does not have: {', '.join(hints)}; "
                                  f"its parameters: {', '.join(n for n in known if n != 'use_sim_time')}")
    return unknown


def user_arguments(prog: str, args: list[str], hint: Callable[[str], str] | None = None) -> list[str]:
    """``args`` without the ROS ones (``--ros-args ...``); a malformed ROS argument is a one-line ConfigError.

    rcl refuses e.g. ``-p tilings:=[{dims:[0,1]}]`` (a value that is not a YAML scalar or
    list) with ``RCLInvalidROSArgsError`` and a traceback when nothing catches it.  The line
    ends with how to quote a YAML value, or with ``hint(rcl's message)`` where that says more.
    """
    from rclpy.utilities import remove_ros_args

    try:
        return remove_ros_args([prog, *args])[1:]
    except Exception as exc:  # noqa: BLE001 - rcl's argument errors have no public type
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        first = first.split(", at /")[0]
        if type(exc).__name__ == "UnknownROSArgsError":
            raise ConfigError(f"unknown ROS arguments {first} (after --ros-args come only ROS ones: -p, -r, "
                              "--params-file, --log-level ...; the program's own options, such as --help, "
                              "go before it)") from None
        how = (hint(first) if hint else "") or "quote a YAML value: -p 'name:=\"[...]\"'"
        raise ConfigError(f"invalid ROS arguments: {first} ({how})") from None


def check_command_line(prog: str, args: list[str], usage: str | Callable[[], str], *,
                       unexpected: Callable[[list[str]], str] | None = None,
                       hint: Callable[[str], str] | None = None) -> int | None:
    """A node program's command line, checked before any node exists: None to go on, else the exit status.

    The ROS arguments are left for rclpy; of the rest, ``-h``/``--help`` prints ``usage`` on
    stdout (0), and anything else is one line on stderr (2): ``unexpected(rest)``, or by
    default that parameters go after ``--ros-args``.  A malformed ROS argument is one line
    too (2), ending with ``hint(rcl's message)`` where that is not empty (e.g. how to quote
    the one parameter that takes a mapping), else with how to quote a YAML value.  Every
    program of :mod:`sutton_rl.ros` starts with this, so they refuse alike.
    """
    try:
        rest = user_arguments(prog, args, hint)
    except ConfigError as exc:
        print(f"{prog}: {exc}", file=sys.stderr)
        return 2
    if any(a in ("-h", "--help") for a in rest):
        print(usage() if callable(usage) else usage)
        return 0
    if rest:
        line = unexpected(rest) if unexpected else (
            f"{prog}: unexpected arguments {rest}; parameters go after --ros-args -p NAME:=VALUE (see --help)")
        print(line, file=sys.stderr)
        return 2
    return None
