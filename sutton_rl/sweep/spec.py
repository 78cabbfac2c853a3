"""The sweep file: a validated :class:`SweepConfig` (grids, tasks, measures), loaded once.


A sweep file (YAML, ``config/sweep_*.yaml``) names one or more base experiments (an
experiment file and a variant, loaded with :func:`sutton_rl.experiment.load_experiment`) and
the grids to cross with them::

    name: figure6_mountain_car
    tasks:
      - {experiment: mountain_car.yaml, variant: figure6}   # relative to the sweep file
    traces: [accumulate, replace]
    lambdas: [0, 0.3, 0.5, 0.7, 0.8, 0.9, 0.95, 0.99, 1]
    alphas: [0.1, 0.2, 0.4, 0.6, 0.8, 1.0, 1.2]   # or {lambda: [alphas...], ...}
    runs: 30
    trials: 20          # trials per run (default: the base experiment's trials)
    first_n: 20         # the measure averages trials 1..first_n of every run
    measure: steps      # or cost (= -return), rms_error, failures_per_100k, per trial
    max_steps: 5000      # per-trial step limit (required: a diverging run must end)
    capped: count_as_cap
    seed: 1996
    batch_runs: 64      # runs per runner call when not recording (results do not depend on it)
    record: true        # every trial as MCAP (docs/RECORDING.md), one file per cell
    snapshot_every: 0   # weight snapshots every N trials (0: at the end of each run)

Every task entry may override ``trials``, ``first_n``, ``measure`` and ``max_steps``, give
a ``label`` (default: the task name) that names its cells, and change the base experiment
with ``agent`` and ``plant`` mappings, merged over it as a variant is (the protocol options
of docs/REPLICATION.md, e.g. ``agent: {value: mean, delta_q: stale}``, ``plant: {start:
valley}``); the cell fingerprints then hold them, so such tasks are cells of their own.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sutton_rl.core.config import ConfigError, _check_keys, _deep_merge, _fail, _is_int, _is_real, check_agent_value
from sutton_rl.experiment import (
    MAX_STEPS_LIMIT,
    ExperimentConfig,
    check_renamed,
    experiment_from_dict,
    experiment_to_dict,
    load_experiment,
)
from sutton_rl.yamlfile import load_yaml
from sutton_rl_env.registry import PLANTS

#: The per-trial measures, ``f(steps, returns, errors) -> float64[runs, trials]`` (lower is
#: better); ``errors`` is the RMS value error after each trial of a prediction task, else None.
MEASURES: dict[str, Callable[[np.ndarray, np.ndarray, np.ndarray | None], np.ndarray]] = {
    "steps": lambda steps, returns, errors: steps.astype(np.float64),
    # The paper's puddle-world "cost per trial": the negated return.
    "cost": lambda steps, returns, errors: -returns.astype(np.float64),
    # Figure 7's random walk: the RMS error of the value estimates after the trial.
    "rms_error": lambda steps, returns, errors: np.asarray(errors, dtype=np.float64).copy(),
    # Figure 7's cart-pole: failures (a reward of -1 each, 0 otherwise) per 100,000 steps.
    "failures_per_100k": lambda steps, returns, errors: -returns.astype(np.float64) * 1e5 / np.maximum(steps, 1),
}
#: Measures made of a prediction task's value errors (its plant must know its true values).
ERROR_MEASURES = frozenset({"rms_error"})

#: How a trial that hit the step cap enters the measure.  The only policy: with the value it
#: had when it was cut off (its capped step count, its cost so far), and the number of capped
#: trials is reported next to the measure.  A capped trial is never dropped: dropping it would
#: reward exactly the settings that fail.
CAPPED_POLICIES: dict[str, str] = {
    "count_as_cap": "a capped trial counts with its capped value; capped trials are counted in the results",
}

_TOP_KEYS = {
    "name", "description", "tasks", "traces", "lambdas", "alphas", "runs", "trials", "first_n",
    "measure", "max_steps", "capped", "seed", "batch_runs", "record", "snapshot_every",
}
_TASK_KEYS = {"experiment", "variant", "label", "trials", "first_n", "measure", "max_steps", "agent", "plant"}


class SweepError(RuntimeError):
    """A sweep cannot go on (a journal that does not parse, a run that keeps aborting...)."""


# ----------------------------------------------------------------------------- configuration


def _check_pos_int(where: str, value: object, minimum: int = 1, maximum: int | None = None) -> None:
    if not _is_int(value) or value < minimum or (maximum is not None and value > maximum):
        _fail(where, value, f"an integer >= {minimum}" if maximum is None else f"an integer in [{minimum}, {maximum}]")


@dataclass(frozen=True)
class SweepTask:
    """One base experiment of a sweep, with its trial count, measure and step cap.

    ``base`` is the loaded experiment (file + variant) before the sweep's grids apply.
    """

    label: str
    experiment: str
    variant: str | None
    base: ExperimentConfig
    trials: int
    first_n: int
    measure: str
    max_steps: int

    def __post_init__(self) -> None:
        if not isinstance(self.label, str) or not self.label or "/" in self.label:
            _fail("tasks[].label", self.label, "a non-empty name without '/' (it starts each cell key)")
        _check_pos_int(f"tasks[{self.label}].trials", self.trials)
        _check_pos_int(f"tasks[{self.label}].first_n", self.first_n)
        if self.first_n > self.trials:
            _fail(f"tasks[{self.label}].first_n", self.first_n, f"at most trials = {self.trials}")
        if self.measure not in MEASURES:
            _fail(f"tasks[{self.label}].measure", self.measure, f"one of {sorted(MEASURES)}")
        if self.measure in ERROR_MEASURES and PLANTS[self.base.task.name].true_values is None:
            _fail(f"tasks[{self.label}].measure", self.measure, "steps, cost or failures_per_100k: "
                  f"{self.base.task.name} is a control task (rms_error needs a prediction task, whose plant knows "
                  "its true values, e.g. random_walk)")
        _check_pos_int(f"tasks[{self.label}].max_steps", self.max_steps, maximum=MAX_STEPS_LIMIT)


@dataclass(frozen=True)
class SweepConfig:
    """A validated sweep: tasks × traces × λ × α cells, ``runs`` runs each.

    ``alphas`` holds one ``(λ, α values)`` pair per λ, in the order of ``lambdas`` (a plain
    list in the file gives every λ the same values).
    """

    name: str
    tasks: tuple[SweepTask, ...]
    traces: tuple[str, ...]
    lambdas: tuple[float, ...]
    alphas: tuple[tuple[float, tuple[float, ...]], ...]
    runs: int
    seed: int = 0
    capped: str = "count_as_cap"
    batch_runs: int = 64
    record: bool = True
    snapshot_every: int = 0
    description: str = ""
    source: str = ""

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name or any(c in self.name for c in "/\\"):
            _fail("name", self.name, "a non-empty name without path separators (it names the output folder)")
        if not self.tasks:
            _fail("tasks", list(self.tasks), "a non-empty list of {experiment: file, variant: name}")
        labels = [t.label for t in self.tasks]
        dup = sorted({x for x in labels if labels.count(x) > 1})
        if dup:
            _fail("tasks[].label", dup[0], "unique labels (give tasks of the same plant a label each)")
        self._check_grid("traces", self.traces)
        for tr in self.traces:
            check_agent_value("trace", tr, "traces[]")
        self._check_grid("lambdas", self.lambdas)
        for lam in self.lambdas:
            check_agent_value("lambda", lam, "lambdas[]")
        if [lam for lam, _ in self.alphas] != list(self.lambdas):
            _fail("alphas", dict(self.alphas), f"one list of alphas for each lambda in {list(self.lambdas)}")
        checked: set[int] = set()  # a plain list is one tuple shared by every λ: check it once
        for lam, values in self.alphas:
            if id(values) in checked:
                continue
            checked.add(id(values))
            self._check_grid(f"alphas[lambda={lam!r}]", values)
            for a in values:
                check_agent_value("alpha", a, f"alphas[lambda={lam!r}][]")
        _check_pos_int("runs", self.runs)
        _check_pos_int("seed", self.seed, 0)
        if self.capped not in CAPPED_POLICIES:
            _fail("capped", self.capped, f"one of {sorted(CAPPED_POLICIES)} ({'; '.join(CAPPED_POLICIES.values())})")
        _check_pos_int("batch_runs", self.batch_runs)
        if not isinstance(self.record, bool):
            _fail("record", self.record, "true (record every trial as MCAP, the default) or false")
        _check_pos_int("snapshot_every", self.snapshot_every, 0)

    @staticmethod
    def _check_grid(where: str, values: Sequence[Any]) -> None:
        if len(values) == 0:
            _fail(where, list(values), "a non-empty list")
        if len(set(values)) != len(values):
            _fail(where, list(values), "distinct values")

    def alphas_for(self, lam: float) -> tuple[float, ...]:
        """The α values swept at ``lam``."""
        return dict(self.alphas)[lam]

    @property
    def n_cells(self) -> int:
        """Number of cells (task × trace × λ × α)."""
        return len(self.tasks) * len(self.traces) * sum(len(v) for _, v in self.alphas)


def _grid(where: str, value: Any) -> tuple[Any, ...]:
    if value is None:
        _fail(where, value, "required: a non-empty list")
    if isinstance(value, (str, bytes)) or not isinstance(value, Sequence):
        _fail(where, value, "a list")
    return tuple(float(v) if _is_real(v) and where != "traces" else v for v in value)


def _resolve(base_dir: Path, path: str) -> Path:
    p = Path(path)
    return p if p.is_absolute() else base_dir / p


def sweep_from_dict(data: Mapping[str, Any], base_dir: str | Path = ".", source: str = "") -> SweepConfig:
    """Build a :class:`SweepConfig`; experiment paths are relative to ``base_dir``."""
    check_renamed("", data)
    _check_keys("sweep", data, _TOP_KEYS)
    base_dir = Path(base_dir)
    raw_tasks = data.get("tasks")
    if not isinstance(raw_tasks, Sequence) or isinstance(raw_tasks, (str, bytes)) or not raw_tasks:
        _fail("tasks", raw_tasks, "a non-empty list of {experiment: file, variant: name}")
    if "max_steps" not in data and not all(isinstance(t, Mapping) and "max_steps" in t for t in raw_tasks):
        _fail("max_steps", None, "required: the per-trial step limit (an integer >= 1), "
              "at the top or in every task; diverging runs must end")
    tasks = []
    for i, t in enumerate(raw_tasks):
        check_renamed(f"tasks[{i}]", t)
        _check_keys(f"tasks[{i}]", t, _TASK_KEYS)
        if "experiment" not in t:
            _fail(f"tasks[{i}].experiment", None, "required: an experiment file (e.g. mountain_car.yaml)")
        path = _resolve(base_dir, str(t["experiment"]))
        if not path.is_file():
            _fail(f"tasks[{i}].experiment", t["experiment"], f"an existing experiment file (looked for {path})")
        variant = t.get("variant")
        try:
            base = load_experiment(path, variant)
            base = _with_overrides(base, t.get("agent"), t.get("plant"), f"tasks[{i}]")
        except ConfigError as exc:
            raise ConfigError(f"tasks[{i}] ({path}, variant {variant!r}): {exc}") from exc
        if not base.task.registered:  # a sweep runs its plants itself: only the ones it has
            _fail(f"tasks[{i}].experiment", t["experiment"], f"an experiment of a registered task ({path} describes "
                  f"the plant {base.task.name!r}, which a sweep cannot run: run it with sutton-rl learner)")
        trials = t.get("trials", data.get("trials", base.trials))
        tasks.append(
            SweepTask(
                label=t.get("label", base.task.name),
                experiment=str(path),
                variant=variant,
                base=base,
                trials=trials,
                first_n=t.get("first_n", data.get("first_n", trials)),
                measure=t.get("measure", data.get("measure", "steps")),
                max_steps=t.get("max_steps", data.get("max_steps")),
            )
        )
    lambdas = _grid("lambdas", data.get("lambdas"))
    raw_alphas = data.get("alphas")
    if isinstance(raw_alphas, Mapping):
        by_lam = {float(k) if _is_real(k) else k: v for k, v in raw_alphas.items()}
        extra = [k for k in by_lam if k not in lambdas]
        if extra:
            _fail("alphas", extra[0], f"a lambda of lambdas {list(lambdas)} as key")
        alphas = tuple((lam, _grid(f"alphas[lambda={lam!r}]", by_lam.get(lam))) for lam in lambdas)
    else:
        values = _grid("alphas", raw_alphas)
        alphas = tuple((lam, values) for lam in lambdas)
    if "runs" not in data:
        _fail("runs", None, "required: runs per cell (an integer >= 1)")
    return SweepConfig(
        name=data.get("name", Path(source).stem if source else "sweep"),
        tasks=tuple(tasks),
        traces=_grid("traces", data.get("traces")),
        lambdas=lambdas,
        alphas=alphas,
        runs=data["runs"],
        seed=data.get("seed", 0),
        capped=data.get("capped", "count_as_cap"),
        batch_runs=data.get("batch_runs", 64),
        record=data.get("record", True),
        snapshot_every=data.get("snapshot_every", 0),
        description=str(data.get("description", "")).strip(),
        source=source,
    )


def _with_overrides(base: ExperimentConfig, agent: Any, plant: Any, where: str) -> ExperimentConfig:
    """``base`` with a task entry's ``agent`` and ``plant`` mappings merged over it (as a variant is)."""
    if agent is None and plant is None:
        return base
    for key, value in (("agent", agent), ("plant", plant)):
        if value is not None and not isinstance(value, Mapping):
            _fail(f"{where}.{key}", value, "a mapping of fields to values, e.g. {value: mean} / {start: valley}")
    data = experiment_to_dict(base)
    data = _deep_merge(data, {"agent": dict(agent or {}), "task": {"plant": dict(plant or {})}})
    return experiment_from_dict(data)


def load_sweep(path: str | Path) -> SweepConfig:
    """Load and validate a sweep file; nothing runs before it passes."""
    path = Path(path)
    data = load_yaml(path)
    try:
        return sweep_from_dict(data or {}, path.parent, str(path))
    except TypeError as exc:  # e.g. an unhashable grid value
        raise ConfigError(f"{path}: {exc}") from exc
