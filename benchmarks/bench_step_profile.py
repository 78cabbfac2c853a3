"""Where one agent step's time goes: each part of the step timed alone, against the whole step.

Usage: ``.venv/bin/python benchmarks/bench_step_profile.py [TREE]`` (default: this tree
give an
exported tree, e.g. of commit 7adfb39, to profile that code).  Ten runs of mountain car with
bench_core.py's setting (10 tilings of 9x9, λ 0.9, replacing traces, 100 trials) are recorded;
then compiled loops replay their states and actions through one part at a time: the plant's
step, the features (``active_tiles``), Q of all actions (``q_values``), Q of one action
(``_q``), two uniform draws, a 3-element ``np.empty`` and the whole ε-greedy choice.  Each
line is CPU nanoseconds per step and its share of a full runner step (one thread, 60 runs x
100 trials).  The parts are timed through the same function calls the kernel makes, so
what a call costs shows in them
what is not listed (the trace and weight update, calls
between the kernel's functions, the trial's bookkeeping) is the rest of the full step.
"""
import sys
import time
from pathlib import Path

import numpy as np
from numba import njit

ROOT = sys.argv[1] if len(sys.argv) > 1 else str(Path(__file__).resolve().parents[1])
sys.path.insert(0, ROOT)
from sutton_rl.core import kernel as K  # noqa: E402
from sutton_rl.core.rng import STREAM_AGENT, stream_states, uniform  # noqa: E402
from sutton_rl.core.tiles import TileCoder, active_tiles  # noqa: E402
from sutton_rl.experiment import load_experiment  # noqa: E402
from sutton_rl.runner import _init_agent, _trial, run  # noqa: E402
from sutton_rl_env.kernels import MAX_OBS_DIM, plant_step  # noqa: E402
from sutton_rl_env.registry import PLANTS  # noqa: E402


@njit(cache=False)
def t_plant(task_id, X, A, pprm, rng, reps):
    st = np.zeros(MAX_OBS_DIM)
    s = 0.0
    for _ in range(reps):
        for i in range(X.shape[0]):
            st[0] = X[i, 0]
            st[1] = X[i, 1]
            r, term = plant_step(task_id, st, A[i], pprm, rng)
            s += r + st[0]
    return s

@njit(cache=False)
def t_copy(X, reps):
    st = np.zeros(MAX_OBS_DIM)
    s = 0.0
    for _ in range(reps):
        for i in range(X.shape[0]):
            st[0] = X[i, 0]
            st[1] = X[i, 1]
            s += st[0]
    return s

@njit(cache=False)
def t_feat(ti, tf, hs, X, F, reps):
    s = 0
    for _ in range(reps):
        for i in range(X.shape[0]):
            active_tiles(ti, tf, hs, X[i], F[i])
            s += F[i, 0]
    return s

@njit(cache=False)
def t_q(tab, fs, prm, F, n_act, reps):
    q = np.empty(n_act)
    s = 0.0
    for _ in range(reps):
        for i in range(F.shape[0]):
            K.q_values(tab, fs, prm, F[i], n_act, q)
            s += q[0]
    return s

@njit(cache=False)
def t_q1(tab, fs, prm, F, n_act, A, reps):
    s = 0.0
    for _ in range(reps):
        for i in range(F.shape[0]):
            s += K._q(tab, fs, prm, F[i], n_act, A[i])
    return s

@njit(cache=False)
def t_choose(tab, fs, prm, rng, F, n_act, reps):
    s = 0
    for _ in range(reps):
        for i in range(F.shape[0]):
            a, q = K._choose(tab, fs, prm, rng, F[i], n_act, False)
            s += a
    return s

@njit(cache=False)
def t_draws(rng, n, reps):
    s = 0.0
    for _ in range(reps):
        for i in range(n):
            s += uniform(rng, STREAM_AGENT) + uniform(rng, STREAM_AGENT)
    return s

@njit(cache=False)
def t_alloc(n, n_act, reps):
    s = 0.0
    for _ in range(reps):
        for i in range(n):
            q = np.empty(n_act)
            q[0] = i
            s += q[0]
    return s

def timed(f, *a):
    f(*a[:-1], 1)  # compile / warm
    t0 = time.process_time()
    f(*a)
    return time.process_time() - t0

exp = load_experiment(ROOT + "/config/mountain_car.yaml")
spec = PLANTS["mountain_car"]
coder = TileCoder(exp.agent.tiles)
prm = K.agent_params(exp.agent, coder.n_tilings)
pprm = exp.task.plant_config().to_params()
slots = coder.size * 3
c = coder.n_tilings
Xs, As = [], []
tabs = []
for seed in range(10):
    rng = stream_states(seed)
    tab = np.zeros((slots, 3))
    lst = np.zeros(slots, np.int64)
    flag = np.zeros(slots, np.uint8)
    feat = np.zeros((2, c), np.int64)
    fs = np.zeros(K.NFS)
    ist = np.zeros(K.NIS, np.int64)
    _init_agent(tab, fs, ist, prm, 3, c)
    state = np.zeros(MAX_OBS_DIM)
    rows = np.zeros((5001, 4))
    for ep in range(100):
        st, ret, end = _trial(0, pprm, 2, state, tab, lst, flag, feat, fs, ist, prm, rng, coder.ti, coder.tf, 0, 5000, rows, True)
        Xs.append(rows[:st, :2].copy())
        As.append(rows[:st, 2].astype(np.int64))
    tabs.append((tab, fs))
X = np.ascontiguousarray(np.concatenate(Xs))
A = np.concatenate(As)
n = len(X)
print(f"{ROOT}: {n} recorded steps")
F = np.zeros((n, c), np.int64)
tab, fs = tabs[-1]
rng = stream_states(123)
reps = 5
tot = n * reps
res = {}
res["copy state"] = timed(t_copy, X, reps) / tot
res["plant step (incl copy)"] = timed(t_plant, 0, X, A, pprm, rng, reps) / tot
res["features (active_tiles)"] = timed(t_feat, coder.ti, coder.tf, 0, X, F, reps) / tot
res["Q all actions (q_values)"] = timed(t_q, tab, fs, prm, F, 3, reps) / tot
res["Q one action (_q)"] = timed(t_q1, tab, fs, prm, F, 3, A, reps) / tot
res["two draws"] = timed(t_draws, rng, n, reps) / tot
res["np.empty(3)"] = timed(t_alloc, n, 3, reps) / tot
res["_choose (draws+alloc+Q+argmax)"] = timed(t_choose, tab, fs, prm, rng, F, 3, reps) / tot
run(exp.task, exp.agent, 2, [0, 1], threads=1)
t0 = time.process_time()
r = run(exp.task, exp.agent, 100, list(range(60)), threads=1)
full = (time.process_time() - t0) / r.total_steps
res["FULL step (runner)"] = full
for k, v in res.items():
    print(f"{k:35s} {v*1e9:8.1f} ns  {v/full*100:5.1f} %")
