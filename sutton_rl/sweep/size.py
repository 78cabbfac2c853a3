"""A sweep's size before it starts: cells, runs, an upper bound of agent-steps, memory and MCAP bytes.

Everything here is counted from the :class:`~sutton_rl.sweep.spec.SweepConfig` alone (no cell
is built, no seed drawn), so a 10^7-cell grid or ``runs: 10^12`` is measured in microseconds
and refused before :func:`~sutton_rl.sweep.plan.plan` would try to hold it.  The limits
(:data:`MAX_CELLS`, :data:`MAX_RUNS`, the machine's free memory and disk) are lifted by
``--allow-large`` (node parameter ``allow_large``).
"""

from __future__ import annotations

import os
from dataclasses import dataclass

from sutton_rl.files import free_bytes
from sutton_rl.sweep.spec import SweepConfig
from sutton_rl_env.registry import PLANTS

#: At most this many cells per sweep without ``--allow-large`` (the shipped sweeps have <= 234).
MAX_CELLS = 100_000
#: At most this many runs (cells x runs per cell) without ``--allow-large`` (shipped: <= 7,020).
MAX_RUNS = 10_000_000
#: The override flag every refusal names.
OVERRIDE = "--allow-large"

#: Memory the manager holds per run (its journal record, its outcome, the journal's index:
#: numpy arrays and the objects around them) and per trial, bytes; and per cell (its Cell,
#: experiment and fingerprint).  Measured with tracemalloc (2026-12-24, Figure 6 mountain car):
#: 593 B per cell, 2,177 B per run of 20 trials (34 B of it per trial); rounded up here.
RUN_BYTES, TRIAL_BYTES, CELL_BYTES = 2048, 64, 2048
#: MCAP bytes per agent-step of a recording and per trial.  Measured: config/sweep_small.yaml
#: recorded 2,940,893 bytes for 143,303 agent-steps (20.5 B a step, summaries, snapshots and
#: index included); docs/SWEEPS.md's Figure 6 sweep 1.2 GB for 76.3 M (15.7 B).  The bound of
#: the recording is these times the upper bound of agent-steps (every trial to max_steps).
STEP_BYTES, TRIAL_MCAP_BYTES = 20, 64


@dataclass(frozen=True)
class SweepSize:
    """The size of a sweep: counts and upper bounds (bytes)."""

    cells: int
    runs: int
    agent_steps: int
    memory_bytes: int
    mcap_bytes: int

    def describe(self) -> str:
        """One line: the counts and bounds."""
        mcap = f"{_bytes(self.mcap_bytes)} of MCAP at most" if self.mcap_bytes else "no recording"
        return (f"{self.cells:,} cells, {self.runs:,} runs, at most {self.agent_steps:,} agent-steps, "
                f"about {_bytes(self.memory_bytes)} of memory, {mcap}")


def _bytes(n: int) -> str:
    for unit, size in (("TB", 10**12), ("GB", 10**9), ("MB", 10**6), ("kB", 10**3)):
        if n >= size:
            return f"{n / size:.1f} {unit}"
    return f"{n} bytes"


def sweep_size(sweep: SweepConfig, record: bool) -> SweepSize:
    """Count the sweep without building its cells (Python integers: no overflow)."""
    per_task = len(sweep.traces) * sum(len(v) for _, v in sweep.alphas)
    cells = len(sweep.tasks) * per_task
    runs = cells * sweep.runs
    steps = memory = mcap = 0
    batch_weights = 0
    for t in sweep.tasks:
        weights = t.base.agent.tiles.table_size * PLANTS[t.base.task.name].n_actions * 8
        task_runs = per_task * sweep.runs
        steps += task_runs * t.trials * t.max_steps
        memory += per_task * CELL_BYTES + task_runs * (RUN_BYTES + t.trials * TRIAL_BYTES)
        # A batch holds its runs' weights and traces (and returned weights): 3 tables a run.
        batch = sweep.runs if record else min(sweep.batch_runs, task_runs)
        batch_weights = max(batch_weights, batch * weights * 3)
        if record:
            snaps = 1 + (t.trials // sweep.snapshot_every if sweep.snapshot_every else 0)
            mcap += task_runs * (t.trials * (t.max_steps * STEP_BYTES + TRIAL_MCAP_BYTES) + snaps * weights)
    return SweepSize(cells, runs, steps, memory + batch_weights, mcap)


def free_memory() -> int | None:
    """Available memory (Linux ``MemAvailable``), bytes, or None where it cannot be read."""
    try:
        with open("/proc/meminfo", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return None


def refusal(size: SweepSize, out: str | os.PathLike[str], memory: int | None = None,
            disk: int | None = None) -> str | None:
    """Why the sweep is too large to start (one line naming :data:`OVERRIDE`), or None."""
    memory = free_memory() if memory is None else memory
    disk = free_bytes(out) if disk is None else disk
    if size.cells > MAX_CELLS:
        why = f"{size.cells:,} cells is more than the limit of {MAX_CELLS:,}"
    elif size.runs > MAX_RUNS:
        why = f"{size.runs:,} runs is more than the limit of {MAX_RUNS:,}"
    elif memory is not None and size.memory_bytes > memory:
        why = f"about {_bytes(size.memory_bytes)} of memory is more than the {_bytes(memory)} available"
    elif disk is not None and size.mcap_bytes > disk:
        why = (f"up to {_bytes(size.mcap_bytes)} of recordings is more than the {_bytes(disk)} free "
               f"where {os.fspath(out)} is (--no-record records nothing)")
    else:
        return None
    return f"sweep refused before it started: {why}; {OVERRIDE} runs it anyway"
