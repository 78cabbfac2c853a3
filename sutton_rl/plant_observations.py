"""What ``sutton-rl check-plant`` was asked and saw of a plant, as plain data (no ROS here, no judging).

:class:`CheckConfig` holds the checker's parameters, validated (the node's descriptors
take their ranges from :data:`RANGES`, so both refuse a value in the same words).

:mod:`sutton_rl.ros.check_plant` records into :class:`Observations`: the graph's
endpoints, every ``reset`` call with when it was answered, every ``state``/``reward``
message with its arrival time and its writer's source timestamp, every action sent and
why, the probe windows, and when the plant was last on the graph.
:mod:`sutton_rl.conformance` judges the record.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

from sutton_rl_env.registry import PLANTS

#: The checker's policies.
POLICIES = ("random", "zero")
#: The numeric parameters' ranges, closed at both ends (integers as int, seconds as float).
RANGES: dict[str, tuple[int, int] | tuple[float, float]] = {
    "trials": (1, 1_000_000), "steps": (3, 1_000_000_000), "seed": (0, 2**62), "n_actions": (0, 2**31),
    "timeout": (0.001, 3600.0), "wait": (0.001, 3600.0), "idle": (0.001, 3600.0), "window": (0.001, 3600.0),
}
#: Timing modes a plant can be seen in.
LOCKSTEP, REALTIME = "lockstep", "realtime"
#: Why an action was sent (``Sent.purpose``): driving, the confirmation after a probe, a
#: probe of a rule (``probe:<rule id>``), an action after the trial's end.
DRIVE, CONFIRM = "drive", "confirm"
#: ``Sent.purpose`` of a probe of a rule: this prefix and the rule id.
PROBE = "probe:"


@dataclass(frozen=True)
class Msg:
    """A ``state`` or ``reward`` message as it arrived: monotonic time, segment, data.

    ``src`` is when its writer wrote it (the middleware's source timestamp, ns of the
    writer's clock; ``None`` when not given): the only order two topics' messages keep.
    """

    t: float
    seg: int
    data: tuple[float, ...]
    src: int | None = None

    def key(self) -> tuple[int, int] | None:
        """``(trial, step)``, or ``None`` when the message has no integral, finite key."""
        if len(self.data) < 2:
            return None
        a, b = self.data[0], self.data[1]
        if not (math.isfinite(a) and math.isfinite(b)) or a != int(a) or b != int(b):
            return None
        return int(a), int(b)

    def show(self) -> str:
        """The data as the evidence shows it (integers without ``.0``; long ones cut)."""
        return show(self.data)


@dataclass(frozen=True)
class Sent:
    """An action the checker published: when, in which segment, its data and why."""

    t: float
    seg: int
    data: tuple[int, ...]
    purpose: str


@dataclass
class ResetCall:
    """One ``reset`` call: its segment, when it was made and its answer (``None``: none came)."""

    seg: int
    t: float
    success: bool | None = None
    message: str | None = None
    retried: bool = False  # the first call's answer did not come and it was made again
    answered: float | None = None  # when the answer came (monotonic, as ``t``)


@dataclass(frozen=True)
class Endpoint:
    """A publisher or subscription (or the reset server) of the plant, read from the graph."""

    node: str
    type: str
    qos: str = ""  # its QoS, described
    compatible: str = "ok"  # with the learner's side: ok | warning | error
    reason: str = ""


@dataclass
class Probe:
    """A window in which the checker sent actions the plant must not step on.

    ``t0``: the probes were sent; ``t1``: the confirmation (a valid action for the
    plant's step, ``confirm``) was sent, or the window ended; ``t2``: the window closed.
    ``step`` is the plant's step when probed; ``value`` the valid action index used in
    the probes (real-time plants: a state applying it shows a probe was applied).
    """

    rule: str
    seg: int
    trial: int
    step: int
    t0: float
    probes: tuple[tuple[int, ...], ...]
    value: int
    confirm: int | None = None
    t1: float = math.inf
    t2: float = math.inf

    def holds(self, m: Msg) -> bool:
        """The message arrived in this window."""
        return m.seg == self.seg and self.t0 <= m.t <= self.t2


@dataclass
class Observations:
    """Everything ``check-plant`` saw of one plant; :func:`judge` reads only this."""

    namespace: str
    n_actions: int | None = None  # known (a task or -p n_actions); else the checker uses 0 and 1
    low: tuple[float, ...] | None = None  # the bounds the learner tiles, when known
    high: tuple[float, ...] | None = None
    idle: float = 1.0  # seconds without an action that told lock-step from real-time
    timeout: float = 5.0
    state_pubs: list[Endpoint] = field(default_factory=list)
    reward_pubs: list[Endpoint] = field(default_factory=list)
    action_subs: list[Endpoint] = field(default_factory=list)
    reset_servers: list[Endpoint] = field(default_factory=list)
    mode: str | None = None  # LOCKSTEP | REALTIME once seen
    resets: list[ResetCall] = field(default_factory=list)
    states: list[Msg] = field(default_factory=list)
    rewards: list[Msg] = field(default_factory=list)
    sent: list[Sent] = field(default_factory=list)
    probes: list[Probe] = field(default_factory=list)
    stalls: list[str] = field(default_factory=list)  # valid actions the plant did not answer
    drive_steps: int = 0  # lock-step round trips timed for the rate
    drive_time: float = 0.0
    skipped: str = ""  # why the plant was not driven ('' when it was)
    gave_up: float | None = None  # when the checker stopped waiting for the plant (it did not answer)
    gave_up_on: str = ""  # what it waited for then
    left: float | None = None  # when the plant was seen gone from the graph (None: not seen gone)

    # -- derived views
    def in_probe(self, m: Msg) -> Probe | None:
        """The probe window the message arrived in, if any."""
        for p in self.probes:
            if p.holds(m):
                return p
        return None

    def driven(self, seg: int, trial: int, step: int, before: float) -> Sent | None:
        """The drive/confirm action ``[trial, step, a]`` of segment ``seg`` sent before ``before``."""
        for s in self.sent:
            if (s.seg == seg and s.purpose in (DRIVE, CONFIRM) and s.t <= before and len(s.data) == 3
                    and s.data[0] == trial and s.data[1] == step):
                return s
        return None

    def valid_action(self, a: float) -> bool:
        """``a`` is an action index: an integer in ``range(n_actions)`` (``>= 0`` when unknown)."""
        if not math.isfinite(a) or a != int(a) or a < 0:
            return False
        return self.n_actions is None or a < self.n_actions


def show(data: Sequence[float], limit: int = 8) -> str:
    """``[0, 3, 0, 2, -0.52, 0.013]``: data for the evidence (integers plain, ``…`` past ``limit``)."""
    def one(v: float) -> str:
        if isinstance(v, float) and math.isfinite(v) and v == int(v) and abs(v) < 1e15:
            return str(int(v))
        return f"{v:.6g}" if isinstance(v, float) else str(v)
    items = [one(v) for v in list(data)[:limit]]
    return "[" + ", ".join(items) + (", …" if len(data) > limit else "") + "]"


@dataclass(frozen=True)
class CheckConfig:
    """The checker's parameters, validated; errors name the field, the value and what is allowed."""

    trials: int = 3
    steps: int = 50
    policy: str = "random"
    seed: int = 0
    task: str = ""
    n_actions: int = 0
    low: tuple[float, ...] = ()
    high: tuple[float, ...] = ()
    timeout: float = 5.0
    wait: float = 10.0
    idle: float = 1.0
    window: float = 0.25
    n_known: int | None = field(default=None, init=False)

    def __post_init__(self) -> None:
        def bad(name: str, allowed: str) -> ValueError:
            return ValueError(f"{name} = {getattr(self, name)!r} is invalid: {allowed}")
        for name, (low, high) in RANGES.items():  # as the parameters' descriptors refuse them
            v = getattr(self, name)
            if isinstance(low, int) and (not isinstance(v, int) or isinstance(v, bool) or not low <= v <= high):
                raise bad(name, f"an integer in [{low}, {high}]")
            if isinstance(low, float) and (not isinstance(v, (int, float)) or isinstance(v, bool)
                                           or not low <= v <= high):
                raise bad(name, f"seconds in [{low:g}, {high:g}]")
        if self.policy not in POLICIES:
            raise bad("policy", f"one of {', '.join(POLICIES)}")
        if self.task and self.task not in PLANTS:
            raise bad("task", f"'' or one of {', '.join(sorted(PLANTS))} (it gives n_actions and the bounds)")
        low, high = tuple(float(v) for v in self.low), tuple(float(v) for v in self.high)
        if self.task and not low and not high:
            spec = PLANTS[self.task]
            low, high = tuple(map(float, spec.obs_low)), tuple(map(float, spec.obs_high))
        if len(low) != len(high) or any(not a < b for a, b in zip(low, high)):
            raise ValueError(f"low = {list(low)}, high = {list(high)} are invalid: as many of each, low < high")
        object.__setattr__(self, "low", low)
        object.__setattr__(self, "high", high)
        n = self.n_actions or (PLANTS[self.task].n_actions if self.task else 0)
        if self.task and self.n_actions and self.n_actions != PLANTS[self.task].n_actions:
            raise bad("n_actions", f"{PLANTS[self.task].n_actions} for task {self.task} (or 0)")
        object.__setattr__(self, "n_known", n or None)
