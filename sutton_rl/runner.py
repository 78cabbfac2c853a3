"""The batched in-process runner: many independent runs at once, on all cores.

:func:`run` executes each run's whole sequence of trials inside one compiled, parallel
loop (``numba.prange`` over runs), calling the plant's compiled dynamics and the same
step-kernel functions the learner node calls (:mod:`sutton_rl.core.kernel`) in the same
order.  Each run owns its arrays and its random streams (spawned from its seed), and a
run executes on one thread from start to end, so its results depend only on its seed
and configuration: not on the batch it is in, its position there, or the thread count.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numba
import numpy as np
from numba import njit, prange

from sutton_rl.core import kernel as K
from sutton_rl.core.config import AgentConfig, agent_to_dict
from sutton_rl.core.prediction import rms_error
from sutton_rl.core.records import ABORTED, DIVERGED, END_NAMES, GOAL, TRUNCATED  # noqa: F401 (re-exported)
from sutton_rl.core.rng import batch_stream_states
from sutton_rl.core.tiles import TileCoder
from sutton_rl.experiment import ExperimentConfig, TaskConfig, task_to_dict
from sutton_rl_env.kernels import MAX_OBS_DIM, plant_reset, plant_step
from sutton_rl_env.registry import PLANTS

if TYPE_CHECKING:
    from sutton_rl.mcap.recording import Recording

#: Trajectory rows buffered per chunk on the recording path, in bytes (two buffers
#: alternate: one is filled by the compiled runs while Python writes the other).
RECORD_BUFFER_BYTES = 16 << 20
#: At most this many trials per run and chunk on the recording path.
MAX_TRIALS_PER_CHUNK = 4096
#: The recording path splits a run's trials into at least this many chunks, so that
#: writing one chunk overlaps computing the next for all but the first and the last.
MIN_CHUNKS = 8


@dataclass(frozen=True)
class RunResult:
    """Per-run, per-trial results of :func:`run`.

    ``steps[i, k]`` and ``returns[i, k]`` are run ``i``'s trial ``k``; ``ended[i, k]`` is
    :data:`GOAL`, :data:`TRUNCATED` or :data:`DIVERGED`.  A run that diverged (a TD error
    or weight became inf/NaN, see :mod:`sutton_rl.core.kernel`) ends at that trial: it
    and every later trial are :data:`DIVERGED`, the later ones not run (0 steps, return
    0).  ``weights`` (when asked for) holds each run's final weights as
    ``float64[runs, table_size, n_actions]``.  ``errors`` (a prediction task only, one
    whose plant knows its true values) is the RMS error of the value estimates after each
    trial (:func:`sutton_rl.core.prediction.rms_error`; NaN for a trial not run).
    """

    seeds: tuple[int, ...]
    steps: np.ndarray
    returns: np.ndarray
    ended: np.ndarray
    weights: np.ndarray | None = None
    errors: np.ndarray | None = None

    @property
    def total_steps(self) -> int:
        """Agent steps taken over all runs and trials."""
        return int(self.steps.sum())


@njit(cache=True)
def _init_agent(tab, fs, ist, prm, n_act, c):
    """A fresh learner: every weight at its first value (a state is worth Q0), no traces, trace scale 1."""
    fs[K.P] = 1.0
    ist[K.N_ACT] = n_act
    K.init_weights(tab, prm)


@njit(cache=True)
def _trial(task_id, pprm, obs_dim, state, tab, lst, flag, feat, fs, ist, prm, rng, ti, tf, hash_size, max_steps,
           rows, record):
    """One trial with the step kernel of the learner node; returns (steps, return, end).

    With ``record`` the trajectory goes into ``rows`` (at least ``max_steps + 1`` rows of
    ``[x..., action, reward]``), row by row as :class:`sutton_rl.core.records.TrajectoryBuffer`
    builds it in the learner node: the action taken at a row's state, ``-1`` in the last.
    A divergence (``ist[K.DIV]``) ends the trial at that step with end :data:`DIVERGED`.
    """
    x = state[:obs_dim]
    plant_reset(task_id, state, pprm, rng)
    a = K.begin_trial(tab, lst, flag, feat, fs, ist, prm, rng, ti, tf, hash_size, x, False)
    if record:
        for j in range(obs_dim):
            rows[0, j] = x[j]
        rows[0, obs_dim] = a
        rows[0, obs_dim + 1] = 0.0
    t = 0
    while True:
        r, term = plant_step(task_id, state, a, pprm, rng)
        t += 1
        trunc = (not term) and max_steps > 0 and t >= max_steps
        a = K.decide(tab, lst, flag, feat, fs, ist, prm, rng, ti, tf, hash_size, x, term, False)
        K.learn(tab, lst, flag, feat, fs, ist, prm, r, term or trunc)
        div = ist[K.DIV] != 0
        if record:
            for j in range(obs_dim):
                rows[t, j] = x[j]
            rows[t, obs_dim] = -1.0 if (term or trunc or div) else a
            rows[t, obs_dim + 1] = r
        if div:
            return t, fs[K.RET], DIVERGED
        if term or trunc:
            return t, fs[K.RET], GOAL if term else TRUNCATED


@njit(cache=True)
def _trial_error(tab, fs, prm, ti, tf, hash_size, ex, tv, n_act, c):
    """The RMS error of the value estimates at ``ex`` against ``tv`` (a prediction task), else NaN."""
    if ex.shape[0] == 0:
        return np.nan
    return rms_error(tab, fs, prm, ti, tf, hash_size, ex, tv, n_act, np.zeros(c, dtype=np.int64), np.zeros(n_act))


@njit(cache=True)
def _one_run(task_id, pprm, obs_dim, n_act, slots, ti, tf, hash_size, prm, rng, trials, max_steps,
             steps_out, ret_out, end_out, w_out, keep_w, ex, tv, err_out):
    """One run's trials, start to end, with the step kernel of the learner node.

    ``ex``/``tv``: a prediction task's states and true values (no rows: a control task);
    the RMS error after each trial goes into ``err_out``.
    """
    c = ti.shape[0]
    tab = np.zeros((slots, 3))
    lst = np.zeros(slots, dtype=np.int64)
    flag = np.zeros(slots, dtype=np.uint8)
    feat = np.zeros((2, c), dtype=np.int64)
    fs = np.zeros(K.NFS)
    ist = np.zeros(K.NIS, dtype=np.int64)
    _init_agent(tab, fs, ist, prm, n_act, c)
    state = np.zeros(MAX_OBS_DIM)
    rows = np.zeros((1, obs_dim + 2))  # not recording: never written
    for ep in range(trials):
        steps_out[ep], ret_out[ep], end_out[ep] = _trial(task_id, pprm, obs_dim, state, tab, lst, flag, feat, fs,
                                                         ist, prm, rng, ti, tf, hash_size, max_steps, rows, False)
        err_out[ep] = _trial_error(tab, fs, prm, ti, tf, hash_size, ex, tv, n_act, c)
        if ist[K.DIV] != 0:  # the run ends: its later trials are not run
            for k in range(ep + 1, trials):
                end_out[k] = DIVERGED
            break
    if keep_w:
        K.true_weights(tab, fs, prm, w_out)


@njit(cache=True, parallel=True)
def _run_batch(task_id, pprm, obs_dim, n_act, slots, ti, tf, hash_size, prms, rngs, trials, max_steps,
               steps_out, ret_out, end_out, w_out, keep_w, ex, tv, err_out):
    n = prms.shape[0]
    for i in prange(n):
        _one_run(task_id, pprm, obs_dim, n_act, slots, ti, tf, hash_size, prms[i], rngs[i], trials, max_steps,
                 steps_out[i], ret_out[i], end_out[i], w_out[i], keep_w, ex, tv, err_out[i])


@njit(cache=True, parallel=True, nogil=True)
def _run_chunk(task_id, pprm, obs_dim, ti, tf, hash_size, prms, rngs, tabs, lsts, flags, feats, fss, ists, states,
               trials, max_steps, snapshot_every, done, first, n_tr, tr_steps, tr_ret, tr_end, tr_off, rows,
               w_out, w_flag, ex, tv, tr_err):
    """The recording path: each run goes on from where it stopped, for as many trials as fit.

    The learners live in the persistent per-run arrays (``tabs[i]`` ...), so a run's
    trials are the same calls in the same order as in :func:`_one_run`.  Run ``i``
    records its trajectories one after the other into ``rows[i]`` and stops when the next
    trial might not fit (``max_steps + 1`` rows), after ``tr_steps.shape[1]`` trials, at
    a weight snapshot (every ``snapshot_every`` trials and at the end of the run, taken
    into ``w_out[i]``), or at the end of the run; a run that diverged is at its end
    (``done[i]`` becomes ``trials``).
    """
    n = prms.shape[0]
    cap = rows.shape[1]
    max_tr = tr_steps.shape[1]
    need = max_steps + 1
    for i in prange(n):
        first[i] = done[i]
        w_flag[i] = 0
        used = 0
        k = 0
        while done[i] < trials and k < max_tr and used + need <= cap:
            st, ret, end = _trial(task_id, pprm, obs_dim, states[i], tabs[i], lsts[i], flags[i], feats[i], fss[i],
                                  ists[i], prms[i], rngs[i], ti, tf, hash_size, max_steps, rows[i, used:], True)
            tr_steps[i, k] = st
            tr_ret[i, k] = ret
            tr_end[i, k] = end
            tr_off[i, k] = used
            tr_err[i, k] = _trial_error(tabs[i], fss[i], prms[i], ti, tf, hash_size, ex, tv, ists[i, K.N_ACT],
                                        ti.shape[0])
            used += st + 1
            k += 1
            done[i] += 1
            if end == DIVERGED:
                done[i] = trials
            if done[i] == trials or (snapshot_every > 0 and done[i] % snapshot_every == 0):
                K.true_weights(tabs[i], fss[i], prms[i], w_out[i])
                w_flag[i] = 1
                break
        n_tr[i] = k


@njit(cache=True)
def _init_agents(tabs, fss, ists, prms, n_act, c):
    for i in range(tabs.shape[0]):
        _init_agent(tabs[i], fss[i], ists[i], prms[i], n_act, c)


def _as_agents(agents: AgentConfig | Sequence[AgentConfig], n: int) -> list[AgentConfig]:
    if isinstance(agents, AgentConfig):
        return [agents] * n
    agents = list(agents)
    if len(agents) != n:
        raise ValueError(f"{len(agents)} agent configs for {n} seeds: give one, or one per seed")
    tiles = agents[0].tiles
    for i, a in enumerate(agents):
        if a.tiles != tiles:
            raise ValueError(
                f"agent {i} has another tile layout than agent 0; a batch shares one layout "
                "(run separate batches for separate layouts)"
            )
    return agents


def run(
    task: TaskConfig,
    agents: AgentConfig | Sequence[AgentConfig],
    trials: int,
    seeds: Sequence[int],
    *,
    threads: int | None = None,
    return_weights: bool = False,
    recorder: Recording | None = None,
    snapshot_every: int = 0,
) -> RunResult:
    """Run ``len(seeds)`` independent runs of ``trials`` trials each, in parallel.

    ``agents`` is one config for all runs, or one per run (α, λ, ε, Q0 and the trace kind
    may differ between runs; the tile layout may not).  ``threads`` caps the cores used
    (default: all).  Run ``i`` uses the streams of ``seeds[i]`` (see :mod:`sutton_rl.core.rng`).

    With a ``recorder`` (:class:`sutton_rl.mcap.recording.Recording`) every trial of every run
    is written as ``trial_summary`` + ``trial_trajectory``, and each run's weights at its
    end and every ``snapshot_every`` trials (0: only at the end), with a ``sutton_rl.run``
    metadata record per run; the results are bit-identical to a run without one.
    Recording needs ``task.max_steps`` (it sizes the trajectory buffers).
    """
    seeds = tuple(int(s) for s in seeds)
    if not seeds:
        raise ValueError("seeds is empty: give at least one run seed")
    if int(trials) < 1:
        raise ValueError(f"trials = {trials!r}: an integer >= 1")
    if not isinstance(snapshot_every, int) or isinstance(snapshot_every, bool) or snapshot_every < 0:
        raise ValueError(f"snapshot_every = {snapshot_every!r}: an integer >= 0 (0: at the end of each run only)")
    if recorder is not None and task.max_steps is None:
        raise ValueError("recording needs task.max_steps (the trajectory buffers hold max_steps + 1 rows); "
                         "set a step limit for the task")
    if not task.registered:
        raise ValueError(f"task {task.name!r} is a plant the project does not know (task.interface): the in-process "
                         "runner has no plant for it; run it over topics (sutton-rl learner, with the plant on the "
                         "graph)")
    agent_list = _as_agents(agents, len(seeds))
    spec = PLANTS[task.name]
    coder = TileCoder(agent_list[0].tiles)
    if coder.obs_dim != spec.obs_dim:
        raise ValueError(f"the tile coder spans {coder.obs_dim} dimensions, {task.name} has {spec.obs_dim}")
    n = len(seeds)
    prms = np.stack([K.agent_params(a, coder.n_tilings) for a in agent_list])
    rngs = batch_stream_states(seeds)
    pprm = task.plant_config().to_params()
    steps = np.zeros((n, trials), dtype=np.int64)
    rets = np.zeros((n, trials))
    ended = np.zeros((n, trials), dtype=np.int8)
    # Refuse a table that cannot fit before anything is allocated (one table per run in flight).
    K.check_table_memory(coder.size, spec.n_actions, min(n, threads or os.cpu_count() or 1))
    slots = coder.size * spec.n_actions
    ex, tv = _truth(task)
    errors = np.full((n, trials), np.nan)
    if recorder is not None:
        w_all = _run_recorded(task, agent_list, int(trials), seeds, coder, prms, rngs, pprm, recorder,
                              snapshot_every, threads, steps, rets, ended, ex, tv, errors)
        weights = w_all.reshape(n, coder.size, spec.n_actions) if return_weights else None
        return RunResult(seeds, steps, rets, ended, weights, errors if len(ex) else None)
    w_out = np.zeros((n, slots if return_weights else 0))
    if threads is not None:
        numba.set_num_threads(max(1, min(int(threads), numba.config.NUMBA_NUM_THREADS)))
    try:
        _run_batch(spec.task_id, pprm, spec.obs_dim, spec.n_actions, slots, coder.ti, coder.tf, coder.hash_size,
                   prms, rngs, int(trials), int(task.max_steps or 0), steps, rets, ended, w_out,
                   bool(return_weights), ex, tv, errors)
    finally:
        if threads is not None:
            numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)
    weights = w_out.reshape(n, coder.size, spec.n_actions) if return_weights else None
    return RunResult(seeds, steps, rets, ended, weights, errors if len(ex) else None)


def _truth(task: TaskConfig) -> tuple[np.ndarray, np.ndarray]:
    """A prediction task's evaluation states and true values; no rows for a control task."""
    spec = PLANTS[task.name]
    if spec.true_values is None:
        return np.zeros((0, spec.obs_dim)), np.zeros(0)
    states, values = spec.true_values(task.plant_config())
    return np.ascontiguousarray(states, dtype=np.float64), np.ascontiguousarray(values, dtype=np.float64)


class _ChunkBuffers:
    """What one chunk of the recording path hands from the compiled runs to the writer."""

    def __init__(self, n: int, max_trials: int, cap_rows: int, cols: int, slots: int) -> None:
        self.first = np.zeros(n, dtype=np.int64)
        self.n_tr = np.zeros(n, dtype=np.int64)
        self.steps = np.zeros((n, max_trials), dtype=np.int64)
        self.ret = np.zeros((n, max_trials))
        self.end = np.zeros((n, max_trials), dtype=np.int64)
        self.off = np.zeros((n, max_trials), dtype=np.int64)
        self.err = np.full((n, max_trials), np.nan)
        self.rows = np.zeros((n, cap_rows, cols))
        self.w = np.zeros((n, slots))
        self.w_flag = np.zeros(n, dtype=np.int64)


def _run_recorded(task: TaskConfig, agents: list[AgentConfig], trials: int, seeds: tuple[int, ...],
                  coder: TileCoder, prms: np.ndarray, rngs: np.ndarray, pprm: np.ndarray, recorder: Recording,
                  snapshot_every: int, threads: int | None, steps: np.ndarray, rets: np.ndarray,
                  ended: np.ndarray, ex: np.ndarray, tv: np.ndarray, errors: np.ndarray) -> np.ndarray:
    """The recording path of :func:`run`; fills steps/rets/ended (and errors), returns the final weights."""
    spec = PLANTS[task.name]
    n, c, n_act, obs_dim = len(seeds), coder.n_tilings, spec.n_actions, spec.obs_dim
    slots = coder.size * n_act
    max_steps = int(task.max_steps or 0)
    cols = obs_dim + 2
    # Rows per run and chunk: at least one longest trial, else what the byte budget allows,
    # but no more than a few longest trials, so that writing overlaps computing.
    need = max_steps + 1
    cap_rows = max(need, min(RECORD_BUFFER_BYTES // (n * cols * 8), 4 * need))
    max_trials = max(1, min(MAX_TRIALS_PER_CHUNK, -(-trials // MIN_CHUNKS)))
    bufs = [_ChunkBuffers(n, max_trials, cap_rows, cols, slots) for _ in range(2)]
    tabs = np.zeros((n, slots, 3))
    lsts = np.zeros((n, slots), dtype=np.int64)
    flags = np.zeros((n, slots), dtype=np.uint8)
    feats = np.zeros((n, 2, c), dtype=np.int64)
    fss = np.zeros((n, K.NFS))
    ists = np.zeros((n, K.NIS), dtype=np.int64)
    states = np.zeros((n, MAX_OBS_DIM))
    done = np.zeros(n, dtype=np.int64)
    _init_agents(tabs, fss, ists, prms, n_act, c)
    w_final = np.zeros((n, slots))

    base = dict(recorder.metadata)
    base.update(task=task.name, task_config=json.dumps(task_to_dict(task)), trials=str(trials),
                run_seeds=json.dumps(list(seeds)))
    for i, a in enumerate(agents):
        recorder.write_run_metadata(i, {**base, "agent": json.dumps(agent_to_dict(a))})

    def compute(b: _ChunkBuffers) -> None:
        if threads is not None:  # numba's thread count is per calling thread
            numba.set_num_threads(max(1, min(int(threads), numba.config.NUMBA_NUM_THREADS)))
        _run_chunk(spec.task_id, pprm, obs_dim, coder.ti, coder.tf, coder.hash_size, prms, rngs, tabs, lsts, flags,
                   feats, fss, ists, states, trials, max_steps, snapshot_every, done, b.first, b.n_tr, b.steps,
                   b.ret, b.end, b.off, b.rows, b.w, b.w_flag, ex, tv, b.err)

    def write(b: _ChunkBuffers) -> None:
        for i in range(n):
            k0, nk = int(b.first[i]), int(b.n_tr[i])
            steps[i, k0:k0 + nk] = b.steps[i, :nk]
            rets[i, k0:k0 + nk] = b.ret[i, :nk]
            ended[i, k0:k0 + nk] = b.end[i, :nk]
            errors[i, k0:k0 + nk] = b.err[i, :nk]
            diverged = nk > 0 and b.end[i, nk - 1] == DIVERGED
            if diverged:  # the run ended there: its later trials are not run
                ended[i, k0 + nk:] = DIVERGED
            if recorder.active:
                for k in range(nk):
                    st, off = int(b.steps[i, k]), int(b.off[i, k])
                    recorder.write_trial(i, k0 + k, st, float(b.ret[i, k]), int(b.end[i, k]),
                                         b.rows[i, off:off + st + 1], log_time=time.time_ns())
            if b.w_flag[i]:
                if k0 + nk == trials or diverged:
                    w_final[i] = b.w[i]
                if recorder.active:
                    recorder.write_weights(i, k0 + nk, b.w[i].reshape(coder.size, n_act))

    # The compiled runs fill one buffer (in a worker thread: the chunk function releases
    # the GIL) while this thread writes the other, so serialisation, compression and the
    # file writes overlap the learning.
    with ThreadPoolExecutor(max_workers=1, thread_name_prefix="sutton_rl-runner") as pool:
        cur = 0
        fut = pool.submit(compute, bufs[cur])
        while True:
            fut.result()
            finished = bool((done >= trials).all())
            if not finished:
                fut = pool.submit(compute, bufs[1 - cur])
            write(bufs[cur])
            if finished:
                break
            cur = 1 - cur
    return w_final


def run_experiment(exp: ExperimentConfig, **kwargs) -> RunResult:
    """:func:`run` for an :class:`ExperimentConfig`: its runs, trials and run seeds."""
    return run(exp.task, exp.agent, exp.trials, exp.run_seeds(), **kwargs)


def default_threads() -> int:
    """The cores numba will use (``NUMBA_NUM_THREADS``, else the machine's)."""
    return int(os.environ.get("NUMBA_NUM_THREADS", numba.config.NUMBA_NUM_THREADS))
