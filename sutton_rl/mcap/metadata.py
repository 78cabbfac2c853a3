"""What a recording says about itself, in rosbag2's words and in sutton_rl's.

* rosbag2: the ``offered_qos_profiles`` YAML of a channel (:class:`QosProfile`,
  :func:`qos_yaml`; a contract topic's profile derived from :data:`sutton_rl.contract.TOPICS`
  by :func:`contract_qos`), the ``ros2msg`` schema text and RIHS01 type hash of a message
  type, and the ``rosbag2`` metadata record (:func:`rosbag2_metadata`);
* sutton_rl: the ``sutton_rl`` record (:func:`base_metadata`, :func:`experiment_metadata`,
  with the contract version), a ``sutton_rl.run`` record from a learner's ``run_config``,
  and the trials of a run a recorder never received (:class:`TrialLedger`, written as
  ``missing_trials``: :func:`format_ranges`).

The keys are those of docs/RECORDING.md.
"""

from __future__ import annotations

import functools
import json
import os
import re
import subprocess
import sys
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import yaml

from sutton_rl import __version__, contract
from sutton_rl.core.config import AgentConfig, ConfigError, agent_to_dict
from sutton_rl.experiment import ExperimentConfig, TaskConfig, task_to_dict

#: Value of the ``format`` key of the ``sutton_rl`` metadata record.
FORMAT = "sutton_rl-recording/1"
#: ``mode`` values of the ``sutton_rl`` metadata record.
MODES = ("graph", "inprocess")
#: Name of the configuration metadata record, and of the per-run one (graph mode).
METADATA_NAME = "sutton_rl"
RUN_METADATA_NAME = "sutton_rl.run"
#: Name of the record ``sutton-rl recover`` adds to a file it rebuilt (source, what was cut off).
RECOVERY_METADATA_NAME = "sutton_rl.recovery"
#: Keys of a ``sutton_rl.run`` record a recorder writes at close (docs/RECORDING.md).
MISSING_TRIALS_KEY = "missing_trials"
TRIALS_RECEIVED_KEY = "trials_received"

#: rosbag2's bag metadata version written in the ``rosbag2`` record (Jazzy writes 9).
ROSBAG2_VERSION = 9


# ----------------------------------------------------------------------------- QoS (rosbag2's offered_qos_profiles)

#: An infinite ROS duration as rmw reports it (rosbag2 writes it as 9223372036 s 854775807 ns).
INFINITE_NS = 2**63 - 1
_HISTORY = ("keep_last", "keep_all", "system_default", "unknown")
_RELIABILITY = ("reliable", "best_effort", "system_default", "best_available", "unknown")
_DURABILITY = ("volatile", "transient_local", "system_default", "best_available", "unknown")
_LIVELINESS = ("automatic", "manual_by_topic", "system_default", "best_available", "unknown")


@dataclass(frozen=True)
class QosProfile:
    """One offered QoS profile, as rosbag2 stores it in ``offered_qos_profiles``."""

    history: str = "keep_last"
    depth: int = 10
    reliability: str = "reliable"
    durability: str = "volatile"
    deadline_ns: int = INFINITE_NS
    lifespan_ns: int = INFINITE_NS
    liveliness: str = "automatic"
    liveliness_lease_duration_ns: int = INFINITE_NS
    avoid_ros_namespace_conventions: bool = False

    def __post_init__(self) -> None:
        for name, allowed in (("history", _HISTORY), ("reliability", _RELIABILITY),
                              ("durability", _DURABILITY), ("liveliness", _LIVELINESS)):
            if getattr(self, name) not in allowed:
                raise ConfigError(f"qos.{name} = {getattr(self, name)!r} is invalid: one of {list(allowed)}")
        for name in ("depth", "deadline_ns", "lifespan_ns", "liveliness_lease_duration_ns"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < 0:
                raise ConfigError(f"qos.{name} = {v!r} is invalid: an integer >= 0")

    def as_dict(self) -> dict[str, Any]:
        """The profile as rosbag2's YAML mapping (key order as rosbag2 writes it)."""

        def dur(ns: int) -> dict[str, int]:
            sec, nsec = divmod(ns, 1_000_000_000)
            return {"sec": sec, "nsec": nsec}

        return {
            "history": self.history,
            "depth": self.depth,
            "reliability": self.reliability,
            "durability": self.durability,
            "deadline": dur(self.deadline_ns),
            "lifespan": dur(self.lifespan_ns),
            "liveliness": self.liveliness,
            "liveliness_lease_duration": dur(self.liveliness_lease_duration_ns),
            "avoid_ros_namespace_conventions": self.avoid_ros_namespace_conventions,
        }


def qos_yaml(profiles: Sequence[QosProfile]) -> str:
    """The ``offered_qos_profiles`` channel metadata: a YAML list, as rosbag2 (Jazzy) writes it."""
    if not profiles:
        return ""  # rosbag2 readers (and rosbags) take an empty string as "no profiles"
    return yaml.safe_dump([p.as_dict() for p in profiles], sort_keys=False, default_flow_style=False).rstrip("\n")


def qos_from_yaml(text: str) -> tuple[QosProfile, ...]:
    """The profiles of an ``offered_qos_profiles`` text (the inverse of :func:`qos_yaml`).

    ``ValueError`` (one line) when it is not the YAML list rosbag2 writes.
    """
    if not text.strip():
        return ()
    try:
        items = yaml.safe_load(text)
    except yaml.YAMLError:
        raise ValueError("offered_qos_profiles is not YAML") from None
    if not isinstance(items, list):
        raise ValueError("offered_qos_profiles is not a YAML list")

    def ns(d: Any) -> int:
        return int(d["sec"]) * 1_000_000_000 + int(d["nsec"]) if isinstance(d, Mapping) else INFINITE_NS

    out = []
    for item in items:
        if not isinstance(item, Mapping):
            raise ValueError("offered_qos_profiles holds an entry that is not a mapping")
        try:
            out.append(QosProfile(
                history=str(item.get("history", "keep_last")), depth=int(item.get("depth", 0)),
                reliability=str(item.get("reliability", "reliable")),
                durability=str(item.get("durability", "volatile")),
                deadline_ns=ns(item.get("deadline")), lifespan_ns=ns(item.get("lifespan")),
                liveliness=str(item.get("liveliness", "automatic")),
                liveliness_lease_duration_ns=ns(item.get("liveliness_lease_duration")),
                avoid_ros_namespace_conventions=bool(item.get("avoid_ros_namespace_conventions", False))))
        except (ConfigError, KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"offered_qos_profiles holds a profile that is not one: {exc}") from None
    return tuple(out)


def contract_qos(topic: str) -> tuple[QosProfile, ...]:
    """What the publisher of a contract topic offers (by base name), as rosbag2 stores it.

    Derived from :data:`sutton_rl.contract.TOPICS`: per-step topics keep last
    ``STEP_DEPTH``, trial topics transient local keep last ``TRIAL_DEPTH``, ``weights``
    and ``run_config`` latched.  ``()`` for a topic outside the contract.
    """
    spec = contract.TOPICS.get(topic.rsplit("/", 1)[-1])
    if spec is None:
        return ()
    q = spec.qos
    return (QosProfile(history=q.history, depth=q.depth, reliability=q.reliability, durability=q.durability),)


# ----------------------------------------------------------------------------- message definitions

# rosbag2's LocalMessageDefinitionSource, reproduced: the .msg text of the type, then for
# each dependency (sorted, each once) a newline, 80 '=', 'MSG: <pkg>/<Type>' and its text.
_MSG_FIELD_TYPE = re.compile(r"(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+")
_PRIMITIVES = frozenset({"bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16",
                         "int32", "uint32", "int64", "uint64", "string", "wstring"})
_DELIMITER = "=" * 80 + "\n"
_TYPE_NAME = re.compile(r"^([A-Za-z][A-Za-z0-9_]*)/(?:(msg)/)?([A-Za-z][A-Za-z0-9_]*)$")


def normalize_type(type_name: str) -> str:
    """``pkg/Type`` or ``pkg/msg/Type`` -> ``pkg/msg/Type``; ValueError otherwise."""
    m = _TYPE_NAME.match(type_name)
    if not m:
        raise ValueError(f"message type {type_name!r} is invalid: use pkg/msg/Type, "
                         f"e.g. {contract.FLOAT64_MULTI_ARRAY}")
    return f"{m.group(1)}/msg/{m.group(3)}"


@functools.lru_cache(maxsize=1)
def _typestore() -> Any:
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY)


def _share_dir(package: str) -> Path | None:
    """``<prefix>/share/<package>`` of the first ament prefix that registers the package."""
    prefixes = [p for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    prefixes.append(sys.prefix)  # the PyPI ROS wheels install into the interpreter's prefix
    for prefix in prefixes:
        if (Path(prefix) / "share" / "ament_index" / "resource_index" / "packages" / package).is_file():
            return Path(prefix) / "share" / package
    return None


def _local_definition(type_name: str) -> str | None:
    """The full definition from the installed ``.msg`` files (what rosbag2 writes), or None."""
    seen: set[str] = set()

    def text_of(name: str) -> str | None:
        m = _TYPE_NAME.match(name)
        if not m:
            return None
        pkg, typ = m.group(1), m.group(3)
        share = _share_dir(pkg)
        if share is None or not (share / "msg" / f"{typ}.msg").is_file():
            return None
        text = (share / "msg" / f"{typ}.msg").read_text(encoding="utf-8")
        deps = set()
        for t in _MSG_FIELD_TYPE.findall(text):
            if t not in _PRIMITIVES:
                deps.add(t if "/" in t else f"{pkg}/{t}")
        out = text
        for dep in sorted(deps):
            if dep in seen:
                continue
            seen.add(dep)
            sub = text_of(dep)
            if sub is None:
                return None
            out += "\n" + _DELIMITER + f"MSG: {dep}\n" + sub
        return out

    return text_of(type_name)


@functools.lru_cache(maxsize=None)
def message_definition(type_name: str) -> str:
    """The ``ros2msg`` schema text of ``type_name`` with its dependencies, as rosbag2 writes it.

    Taken from the installed ``.msg`` files when a ROS 2 install (or the ROS wheels)
    provides them, which is exactly rosbag2's text; otherwise generated by the rosbags
    typestore for ROS 2 Jazzy (same types, comments left out).  ValueError if neither
    knows the type.
    """
    name = normalize_type(type_name)
    text = _local_definition(name)
    if text is not None:
        return text
    ts = _typestore()
    if name not in ts.types:
        raise ValueError(f"message type {name!r} is unknown: no .msg file installed and not in the ROS 2 typestore")
    return ts.generate_msgdef(name, ros_version=2)[0]


@functools.lru_cache(maxsize=None)
def type_hash(type_name: str) -> str:
    """The RIHS01 type hash of ``type_name`` (rosbag2's ``type_description_hash``), '' if unknown."""
    name = normalize_type(type_name)
    ts = _typestore()
    return ts.hash_rihs01(name) if name in ts.types else ""


# ----------------------------------------------------------------------------- the sutton_rl records


@functools.lru_cache(maxsize=1)
def git_commit() -> str:
    """The commit of the checkout this package runs from, or ``unknown``."""
    here = Path(__file__).resolve().parent
    try:
        # Only a checkout that tracks this very file counts: an install inside some other
        # repository (a venv in a project) must not report that project's commit.
        subprocess.run(["git", "-C", str(here), "ls-files", "--error-unmatch", Path(__file__).name],
                       capture_output=True, check=True, timeout=10)
        out = subprocess.run(["git", "-C", str(here), "rev-parse", "HEAD"],
                             capture_output=True, text=True, check=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    commit = out.stdout.strip()
    return commit if re.fullmatch(r"[0-9a-f]{40,64}", commit) else "unknown"


def now_iso() -> str:
    """The current UTC time, ISO 8601 to the second (``2024-05-01T12:00:00Z``)."""
    return datetime.now(timezone.utc).isoformat(timespec="seconds").replace("+00:00", "Z")


def base_metadata(*, mode: str, label: str) -> dict[str, str]:
    """The keys of the ``sutton_rl`` record that do not depend on the experiment."""
    if mode not in MODES:
        raise ValueError(f"mode = {mode!r} is invalid: one of {list(MODES)}")
    return {"format": FORMAT, contract.VERSION_KEY: str(contract.CONTRACT_VERSION), "mode": mode,
            "label": str(label), "version": __version__, "git_commit": git_commit(), "created": now_iso()}


def experiment_metadata(
    task: TaskConfig,
    agent: AgentConfig,
    trials: int,
    seed: int,
    run_seeds: Sequence[int],
    *,
    mode: str,
    label: str,
) -> dict[str, str]:
    """The ``sutton_rl`` metadata record of docs/RECORDING.md (all values strings, JSON inside)."""
    out = base_metadata(mode=mode, label=label)
    out.update({
        "task": task.name,
        "task_config": json.dumps(task_to_dict(task)),
        "agent": json.dumps(agent_to_dict(agent)),
        "trials": str(int(trials)),
        "seed": str(int(seed)),
        "run_seeds": json.dumps([int(s) for s in run_seeds]),
    })
    return out


def metadata_for_experiment(exp: ExperimentConfig, *, mode: str, label: str) -> dict[str, str]:
    """:func:`experiment_metadata` of an :class:`ExperimentConfig`."""
    return experiment_metadata(exp.task, exp.agent, exp.trials, exp.seed, exp.run_seeds(), mode=mode, label=label)


def run_metadata_from_config(cfg: Mapping[str, Any]) -> dict[str, str]:
    """A ``sutton_rl.run`` record (without ``run``) from a learner's ``run_config`` object.

    Keys of docs/RECORDING.md are taken as they are (strings kept, other values as JSON);
    the learner's own keys are mapped onto them: ``max_steps`` (and ``plant``) into
    ``task_config``.  Other keys are kept (e.g. ``evaluate``).
    """
    src = dict(cfg)
    src.pop("run", None)
    if "task_config" not in src and "task" in src:
        src["task_config"] = {"name": src["task"], "max_steps": src.pop("max_steps", None),
                              "plant": src.pop("plant", {})}
    return {str(k): v if isinstance(v, str) else json.dumps(v) for k, v in src.items()}


def rosbag2_metadata(file_name: str, topics: Sequence[tuple[str, str, Sequence[QosProfile], int]],
                     start_ns: int, duration_ns: int, message_count: int) -> str:
    """The ``serialized_metadata`` of the ``rosbag2`` record (rosbag2's bag metadata, v9).

    ``topics`` holds ``(name, type, offered profiles, message count)`` per channel.
    """
    meta = {
        "version": ROSBAG2_VERSION,
        "storage_identifier": "mcap",
        "duration": {"nanoseconds": duration_ns},
        "starting_time": {"nanoseconds_since_epoch": start_ns},
        "message_count": message_count,
        "topics_with_message_count": [{
            "topic_metadata": {
                "name": name,
                "type": type_name,
                "serialization_format": "cdr",
                "offered_qos_profiles": [p.as_dict() for p in qos],
                "type_description_hash": type_hash(type_name),
            },
            "message_count": count,
        } for name, type_name, qos, count in topics],
        "compression_format": "",
        "compression_mode": "",
        "relative_file_paths": [file_name],
        "files": [{"path": file_name, "starting_time": {"nanoseconds_since_epoch": start_ns},
                   "duration": {"nanoseconds": duration_ns}, "message_count": message_count}],
        "custom_data": None,
        "ros_distro": os.environ.get("ROS_DISTRO", "jazzy"),
    }
    return yaml.safe_dump(meta, sort_keys=False, default_flow_style=False)


# ----------------------------------------------------------------------------- trials a recorder missed


def format_ranges(values: Iterable[int]) -> str:
    """``[0, 1, 2, 5, 7, 8]`` -> ``"0-2,5,7-8"`` (``""`` for none): the ``missing_trials`` form."""
    spans: list[list[int]] = []
    for v in sorted({int(x) for x in values}):
        if spans and v == spans[-1][1] + 1:
            spans[-1][1] = v
        else:
            spans.append([v, v])
    return ",".join(str(a) if a == b else f"{a}-{b}" for a, b in spans)


def parse_ranges(text: str) -> list[int]:
    """The inverse of :func:`format_ranges`; ``ValueError`` (one line) on anything else."""
    out: list[int] = []
    for part in filter(None, (p.strip() for p in str(text).split(","))):
        lo, sep, hi = part.partition("-")
        try:
            a, b = int(lo), int(hi) if sep else int(lo)
        except ValueError:
            raise ValueError(f"{part!r} is not a trial index or a range a-b") from None
        if a < 0 or b < a:
            raise ValueError(f"{part!r} is not a range a-b with 0 <= a <= b")
        out.extend(range(a, b + 1))
    return out


class TrialLedger:
    """The trials a recorder received, per run, against the trials each run announced.

    A run is announced by its ``run_config`` (``trials`` per run, 0 = until stopped);
    each ``trial_summary`` recorded is noted with :meth:`saw`.  :meth:`missing` is what
    the run announced and never arrived: a recorder that joined late misses the trials
    published before the last ``TRIAL_DEPTH`` the learner keeps; one closed early misses
    the tail (so does a run stopped early: the recorder cannot tell the two apart).
    """

    def __init__(self) -> None:
        self._announced: dict[int, int] = {}
        self._seen: dict[int, set[int]] = {}

    def announce(self, run: int, trials: int) -> None:
        """Run ``run`` has ``trials`` trials (0: until stopped)."""
        self._announced[int(run)] = max(0, int(trials))
        self._seen.setdefault(int(run), set())

    def saw(self, run: int, trial: int) -> None:
        """A summary of trial ``trial`` of run ``run`` was recorded."""
        self._seen.setdefault(int(run), set()).add(int(trial))

    @property
    def runs(self) -> list[int]:
        """The announced runs, in order."""
        return sorted(self._announced)

    def announced(self, run: int) -> int:
        """The trials run ``run`` announced (0: until stopped, or not announced)."""
        return self._announced.get(int(run), 0)

    def missing(self, run: int) -> list[int]:
        """Trials of ``run`` never received (``trials = 0``: the gaps below the last one seen)."""
        seen = self._seen.get(int(run), set())
        n = self._announced.get(int(run), 0) or (max(seen) + 1 if seen else 0)
        return [k for k in range(n) if k not in seen]

    def keys(self, run: int) -> dict[str, str]:
        """The ``sutton_rl.run`` keys of ``run``: ``trials_received`` and ``missing_trials``."""
        seen = self._seen.get(int(run), set())
        return {TRIALS_RECEIVED_KEY: str(len(seen)), MISSING_TRIALS_KEY: format_ranges(self.missing(run))}
