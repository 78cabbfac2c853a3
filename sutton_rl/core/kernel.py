"""The compiled Sarsa(λ) step kernel, shared by the learner node and the batched runner.

One run's learner lives in a handful of flat arrays (:class:`AgentMemory` owns them), so
the same ``@njit`` functions serve one run at batch size 1 (the learner node) and N runs
inside the runner's parallel loop.  Per step the node calls :func:`decide` (features of
s', then a' by ε-greedy) and :func:`learn` (Figure 1's trace and weight update), in that
order, so a' can be published before learning.

Exact lazy traces
-----------------
Figure 1 decays every trace and moves every weight on every step.  Here a step costs
O(c × actions) instead: with ``p = λ^t`` (t steps since the last *rebase*) a trace is
stored scaled, ``e(i) = p · z(i)``, and the weight change of every step is folded into
one running sum ``D = Σ_k coef_k · p_k``.  A weight's true value is

    w(i) = w_stored(i) + β · z(i) · (D − mark(i)),      β = α / c,

where ``mark(i)`` is the value of D when ``z(i)`` last changed; before a trace changes
its weight is brought up to date (*folded*).  Decaying all traces is ``p *= λ``.  When
``p`` would fall under :data:`REBASE_BELOW` (where ``1 / p`` starts to cost precision,
every few dozen steps for small λ and on every step for λ = 0) all touched entries are
folded, their traces multiplied out, traces below :data:`DROP_BELOW` dropped, and
``p, D`` reset; at the end of a trial all touched entries are folded and cleared.  Each
touched entry is folded a bounded number of times, so the amortised cost stays O(c ×
actions) per step; the tests prove the weights equal a dense-trace implementation's to
1e-9.

True online Sarsa(λ) (van Seijen & Sutton 2014) uses the same machinery: its dutch
trace decays the same way, its ``α(δ + Q − Q_old) e`` term goes into D, and its
``−α(Q − Q_old) ψ`` term touches only the active entries, so it also costs O(c ×
actions) per step.

Protocol options
----------------
Three agent options (:class:`~sutton_rl.core.config.AgentConfig`; the defaults are the
paper's reading and leave every number as it was) change a few numbers, not the machinery:

* ``value = mean``: Q is the mean of the active weights, not their sum: ``q_values`` and
  ``_q`` multiply the sum by ``prm[VSCALE] = 1/c`` (1.0 for ``sum``), β is α/c² and every
  weight starts at ``prm[W0] = Q0`` (Q0/c for ``sum``).  True online traces use ψ = 1/c per
  active tile, which puts one more ``VSCALE`` into the dutch-trace correction.
* ``delta_q = stale``: δ uses ``fs[QSA]``, the Q(s, a) that was computed when a was chosen
  (by ``_choose`` at the trial's start, by ``decide`` as Q(s', a') afterwards), that is
  before the previous step's update, instead of recomputing it.
* ``gamma < 1`` (continuing tasks): δ = r + γ Q(s', a') − Q(s, a) and traces decay by γλ
  (``prm[LAM]`` holds γλ).

Divergence
----------
Too large a step size makes Sarsa(λ) diverge: the TD errors grow geometrically until a
number overflows, and from then on every weight it touches is inf or NaN.  The kernel
watches for that where it costs nothing extra: the TD error δ of every step, the running
sum D it is about to add, and every weight it folds (at a rebase and at the end of each
trial, where every weight a trial changed is folded).  On the first non-finite one it
sets ``ist[DIV]``, does not apply that step's update (the weights keep their last values,
finite unless a fold itself overflowed) and ends the trial; the caller (the runner's loop,
:class:`sutton_rl.learner.Learner`) then ends the run, the trial recorded with the end
code ``diverged`` (:data:`sutton_rl.contract.END_DIVERGED`).  Every path runs these same
functions, so fast mode and the nodes reach the same verdict at the same step.

Speed
-----
The functions of one step are ``inline="always"``: numba then compiles the whole step into
the runner's trial loop (and into each node entry point) instead of calls that pass every
array as a dozen scalars, which cost about half a step (docs/BENCHMARKS.md, "The step
kernel's cost").  Inlining changes no arithmetic: float64, no fastmath, the same sums in
the same order and the same random draws (test/unit/test_golden.py).

Array layout of one run
-----------------------
``tab``   float64[slots, 3]: stored weight, scaled trace z, mark; slot = tile * A + action.
``lst``   int64[slots]: the slots with a trace this trial (first ``ist[NT]`` entries).
``flag``  uint8[slots]: 1 when the slot is in ``lst``.
``feat``  int64[2, c]: row 0 the active tiles F of s, row 1 F' of s'.
``fs``    float64[NFS]: the float scalars named below.
``ist``   int64[NIS]: the integer scalars named below (``ist[DIV]`` is 1 once the run diverged).
``prm``   float64[NPRM]: parameters (α, γλ, ε, Q0, trace code, β, value scale, first weight, stale, γ).
``rng``   uint64[3]: the run's streams; the agent draws only from ``STREAM_AGENT``.
"""

from __future__ import annotations

import os

import numpy as np
from numba import njit

from sutton_rl.core.config import TRACE_CODES, AgentConfig, ConfigError
from sutton_rl.core.rng import STREAM_AGENT, uniform
from sutton_rl.core.tiles import TileCoder, active_tiles

ACCUMULATE = TRACE_CODES["accumulate"]
REPLACE = TRACE_CODES["replace"]
TRUE_ONLINE = TRACE_CODES["true_online"]

# tab columns
W, Z, MARK = 0, 1, 2
# fs: trace scale p, running sum D, Q(s', a') before the update, Q_old (true online), trial return,
# Q(s, a) as computed when a was chosen (the stale estimate, see "Protocol options")
P, D, QN, QOLD, RET, QSA = 0, 1, 2, 3, 4, 5
NFS = 6
# ist: actions, touched count, step in trial, trial count, whether a decision is pending,
# actions of the task, whether the run diverged (see "Divergence" in the module docstring)
A_CUR, A_NEXT, NT, T, TRIALS, PENDING, N_ACT, DIV = 0, 1, 2, 3, 4, 5, 6, 7
NIS = 8
# prm (LAM holds γλ, the per-step decay of a trace; VSCALE is 1 or 1/c, see "Protocol options")
ALPHA, LAM, EPS, Q0, TRACE, BETA, VSCALE, W0, STALE, GAMMA = 0, 1, 2, 3, 4, 5, 6, 7, 8, 9
NPRM = 10

#: Rebase when the trace scale p = λ^t would fall under this.  1/p then stays below
#: 1e4, so folding loses at most about 4 of float64's 16 digits.
REBASE_BELOW = 1e-4
#: At a rebase a trace whose true value is below this is dropped; its remaining effect on
#: any weight is at most β·|δ|·1e-15/(1−λ), far below the 1e-9 exactness tolerance.
DROP_BELOW = 1e-15


def agent_params(cfg: AgentConfig, n_tilings: int) -> np.ndarray:
    """Pack an :class:`AgentConfig` into the kernel's ``prm`` array.

    With the defaults (``value = sum``, ``delta_q = fresh``, ``gamma = 1``) every number the
    compiled code computes is the same, bit for bit, as before the options existed: the
    extra factors are exactly 1.0.
    """
    prm = np.zeros(NPRM)
    prm[ALPHA] = cfg.alpha
    prm[LAM] = cfg.lam * cfg.gamma
    prm[EPS] = cfg.epsilon
    prm[Q0] = cfg.q0
    prm[TRACE] = TRACE_CODES[cfg.trace]
    if cfg.value == "mean":
        prm[BETA] = cfg.alpha / (n_tilings * n_tilings)
        prm[VSCALE] = 1.0 / n_tilings
        prm[W0] = cfg.q0
    else:
        prm[BETA] = cfg.alpha / n_tilings
        prm[VSCALE] = 1.0
        prm[W0] = cfg.q0 / n_tilings
    prm[STALE] = 1.0 if cfg.delta_q == "stale" else 0.0
    prm[GAMMA] = cfg.gamma
    return prm


# ----------------------------------------------------------------------------- weights


@njit(cache=True, inline="always")
def _true_w(tab: np.ndarray, d: float, beta: float, s: int) -> float:
    return tab[s, W] + beta * tab[s, Z] * (d - tab[s, MARK])


@njit(cache=True, inline="always")
def _fold(tab: np.ndarray, d: float, beta: float, s: int) -> None:
    tab[s, W] += beta * tab[s, Z] * (d - tab[s, MARK])
    tab[s, MARK] = d


@njit(cache=True)
def init_weights(tab: np.ndarray, prm: np.ndarray) -> None:
    """Set every weight to ``prm[W0]`` (so a fresh state's value is Q0) and clear traces.

    ``W0`` is Q0 / c when Q is the sum of the c weights, Q0 when it is their mean.
    """
    tab[:, W] = prm[W0]
    tab[:, Z] = 0.0
    tab[:, MARK] = 0.0


@njit(cache=True, inline="always")
def q_values(tab: np.ndarray, fs: np.ndarray, prm: np.ndarray, feats: np.ndarray, n_act: int, out: np.ndarray) -> None:
    """Q(s, b) for every action b, summed tiling by tiling (a fixed order, for determinism)."""
    d = fs[D]
    beta = prm[BETA]
    for b in range(n_act):
        out[b] = 0.0
    for k in range(feats.shape[0]):
        base = feats[k] * n_act
        for b in range(n_act):
            out[b] += _true_w(tab, d, beta, base + b)
    scale = prm[VSCALE]  # 1.0 (sum: exact, no change) or 1/c (mean)
    for b in range(n_act):
        out[b] *= scale


@njit(cache=True, inline="always")
def _q(tab: np.ndarray, fs: np.ndarray, prm: np.ndarray, feats: np.ndarray, n_act: int, a: int) -> float:
    d = fs[D]
    beta = prm[BETA]
    q = 0.0
    for k in range(feats.shape[0]):
        q += _true_w(tab, d, beta, feats[k] * n_act + a)
    return q * prm[VSCALE]


@njit(cache=True, inline="always")
def _q4(tab: np.ndarray, fs: np.ndarray, prm: np.ndarray, feats: np.ndarray, n_act: int):
    """:func:`q_values` for at most 4 actions, in registers: the same sums in the same order."""
    d = fs[D]
    beta = prm[BETA]
    q0 = q1 = q2 = q3 = 0.0
    for k in range(feats.shape[0]):
        base = feats[k] * n_act
        q0 += _true_w(tab, d, beta, base)
        if n_act > 1:
            q1 += _true_w(tab, d, beta, base + 1)
        if n_act > 2:
            q2 += _true_w(tab, d, beta, base + 2)
        if n_act > 3:
            q3 += _true_w(tab, d, beta, base + 3)
    scale = prm[VSCALE]
    return q0 * scale, q1 * scale, q2 * scale, q3 * scale


@njit(cache=True, inline="always")
def _at(q0: float, q1: float, q2: float, q3: float, b: int) -> float:
    if b == 0:
        return q0
    if b == 1:
        return q1
    if b == 2:
        return q2
    return q3


@njit(cache=True, inline="always")
def _choose(tab, fs, prm, rng, feats, n_act, greedy):
    """ε-greedy with ties broken at random; always exactly two uniform draws.

    Returns (action, its Q value).  ``greedy`` forces ε = 0 (evaluation mode).  Up to 4
    actions the values stay in registers (no array per decision: that allocation was a
    twentieth of a step); the decision is the same as the general path's.
    """
    u_eps = uniform(rng, STREAM_AGENT)
    u_pick = uniform(rng, STREAM_AGENT)
    eps = 0.0 if greedy else prm[EPS]
    if n_act <= 4:
        q0, q1, q2, q3 = _q4(tab, fs, prm, feats, n_act)
        if u_eps < eps:
            a = int(u_pick * n_act)
            return a, _at(q0, q1, q2, q3, a)
        best = q0
        for b in range(1, n_act):
            if _at(q0, q1, q2, q3, b) > best:
                best = _at(q0, q1, q2, q3, b)
        n_best = 0
        for b in range(n_act):
            if _at(q0, q1, q2, q3, b) == best:
                n_best += 1
        pick = int(u_pick * n_best)
        for b in range(n_act):
            if _at(q0, q1, q2, q3, b) == best:
                if pick == 0:
                    return b, best
                pick -= 1
        return n_act - 1, _at(q0, q1, q2, q3, n_act - 1)  # unreachable
    q = np.empty(n_act)
    q_values(tab, fs, prm, feats, n_act, q)
    if u_eps < eps:
        a = int(u_pick * n_act)
        return a, q[a]
    best = q[0]
    for b in range(1, n_act):
        if q[b] > best:
            best = q[b]
    n_best = 0
    for b in range(n_act):
        if q[b] == best:
            n_best += 1
    pick = int(u_pick * n_best)
    for b in range(n_act):
        if q[b] == best:
            if pick == 0:
                return b, best
            pick -= 1
    return n_act - 1, q[n_act - 1]  # unreachable; keeps numba's return type fixed


# ----------------------------------------------------------------------------- traces


@njit(cache=True, inline="always")
def _touch(lst: np.ndarray, flag: np.ndarray, ist: np.ndarray, s: int) -> None:
    if flag[s] == 0:
        flag[s] = 1
        lst[ist[NT]] = s
        ist[NT] += 1


@njit(cache=True, inline="always")
def _decay(tab, lst, flag, fs, ist, prm):
    """Multiply every trace by λ: lazily through p, or by a rebase when p gets small."""
    lam = prm[LAM]
    p_new = fs[P] * lam
    if p_new >= REBASE_BELOW:
        fs[P] = p_new
        return
    d = fs[D]
    beta = prm[BETA]
    keep = 0
    for j in range(ist[NT]):
        s = lst[j]
        tab[s, W] += beta * tab[s, Z] * (d - tab[s, MARK])
        if not np.isfinite(tab[s, W]):
            ist[DIV] = 1
        tab[s, MARK] = 0.0
        z = tab[s, Z] * p_new  # the true, decayed trace; p restarts at 1
        if abs(z) >= DROP_BELOW:
            tab[s, Z] = z
            lst[keep] = s
            keep += 1
        else:
            tab[s, Z] = 0.0
            flag[s] = 0
    ist[NT] = keep
    fs[P] = 1.0
    fs[D] = 0.0


@njit(cache=True, inline="always")
def _clear_traces(tab, lst, flag, fs, ist, prm):
    """Fold every touched weight and clear all traces (end of a trial)."""
    d = fs[D]
    beta = prm[BETA]
    for j in range(ist[NT]):
        s = lst[j]
        tab[s, W] += beta * tab[s, Z] * (d - tab[s, MARK])
        if not np.isfinite(tab[s, W]):
            ist[DIV] = 1
        tab[s, Z] = 0.0
        tab[s, MARK] = 0.0
        flag[s] = 0
    ist[NT] = 0
    fs[P] = 1.0
    fs[D] = 0.0


# ----------------------------------------------------------------------------- the step


@njit(cache=True, inline="always")
def begin_trial(tab, lst, flag, feat, fs, ist, prm, rng, ti, tf, hash_size, x, greedy):
    """Figure 1 step 2: F := features(s), a := ε-greedy(F), traces cleared; returns a."""
    _clear_traces(tab, lst, flag, fs, ist, prm)
    active_tiles(ti, tf, hash_size, x, feat[0])
    a, q = _choose(tab, fs, prm, rng, feat[0], ist[N_ACT], greedy)
    fs[QSA] = q
    ist[A_CUR] = a
    ist[A_NEXT] = -1
    ist[T] = 0
    ist[PENDING] = 0
    fs[QOLD] = 0.0
    fs[RET] = 0.0
    return a


@njit(cache=True, inline="always")
def decide(tab, lst, flag, feat, fs, ist, prm, rng, ti, tf, hash_size, x, terminal, greedy):
    """Figure 1 step 5: F' := features(s') and a' := ε-greedy(F'), unless s' is terminal.

    Returns a' (-1 at a terminal state, where no random number is drawn).  Q(s', a') is
    kept for :func:`learn`, which must follow before the next :func:`decide`.
    """
    if terminal:
        ist[A_NEXT] = -1
        fs[QN] = 0.0
    else:
        active_tiles(ti, tf, hash_size, x, feat[1])
        a2, q2 = _choose(tab, fs, prm, rng, feat[1], ist[N_ACT], greedy)
        ist[A_NEXT] = a2
        fs[QN] = q2
    ist[PENDING] = 1
    return ist[A_NEXT]


@njit(cache=True)
def replay_begin(tab, lst, flag, feat, fs, ist, prm, feats, a):
    """:func:`begin_trial` with given features and action (replaying a logged trial)."""
    _clear_traces(tab, lst, flag, fs, ist, prm)
    feat[0, :] = feats
    fs[QSA] = _q(tab, fs, prm, feat[0], ist[N_ACT], a)
    ist[A_CUR] = a
    ist[A_NEXT] = -1
    ist[T] = 0
    ist[PENDING] = 0
    fs[QOLD] = 0.0
    fs[RET] = 0.0


@njit(cache=True)
def replay_decide(tab, lst, flag, feat, fs, ist, prm, feats, a, terminal):
    """:func:`decide` with given F' and a' (replaying a logged transition); no draws."""
    if terminal:
        ist[A_NEXT] = -1
        fs[QN] = 0.0
    else:
        feat[1, :] = feats
        ist[A_NEXT] = a
        fs[QN] = _q(tab, fs, prm, feat[1], ist[N_ACT], a)
    ist[PENDING] = 1


@njit(cache=True, inline="always")
def learn(tab, lst, flag, feat, fs, ist, prm, reward, ended):
    """Figure 1 steps 3 and 6 for the transition (s, a, r, s', a') that decide() saw.

    ``ended`` says the trial ends at s' (terminal or truncated); traces are then cleared
    after the update.  For a truncated trial the update bootstraps from Q(s', a').
    A non-finite δ (or running sum, or folded weight) sets ``ist[DIV]`` and ends the
    trial with that step's update not applied (see "Divergence" above).
    """
    n_act = ist[N_ACT]
    a = ist[A_CUR]
    f = feat[0]
    c = f.shape[0]
    beta = prm[BETA]
    kind = int(prm[TRACE])
    # δ's Q(s, a): with the current weights (fresh), or as computed when a was chosen,
    # before the previous step's update (stale); see "Protocol options".
    q_sa = fs[QSA] if prm[STALE] != 0.0 else _q(tab, fs, prm, f, n_act, a)
    delta = reward + prm[GAMMA] * fs[QN] - q_sa
    if not np.isfinite(delta):
        return _diverged(tab, lst, flag, fs, ist, prm, reward, delta)
    if kind == TRUE_ONLINE:
        # e·ψ with the traces before decay (duplicated tiles count twice, as in ψ).
        e_psi = 0.0
        for k in range(c):
            e_psi += fs[P] * tab[f[k] * n_act + a, Z]
        _decay(tab, lst, flag, fs, ist, prm)
        p = fs[P]
        d = fs[D]
        add = (1.0 - beta * prm[VSCALE] * prm[LAM] * e_psi) / p
        dq = q_sa - fs[QOLD]
        if ist[DIV] != 0 or not np.isfinite(d + (delta + dq) * p):
            return _diverged(tab, lst, flag, fs, ist, prm, reward, delta)
        for k in range(c):
            s = f[k] * n_act + a
            _fold(tab, d, beta, s)
            tab[s, Z] += add
            tab[s, W] -= beta * dq
            _touch(lst, flag, ist, s)
        fs[D] += (delta + dq) * p
        fs[QOLD] = fs[QN]
    else:
        _decay(tab, lst, flag, fs, ist, prm)
        p = fs[P]
        d = fs[D]
        if ist[DIV] != 0 or not np.isfinite(d + delta * p):
            return _diverged(tab, lst, flag, fs, ist, prm, reward, delta)
        inv_p = 1.0 / p
        nt = ist[NT]  # the touched count in a local: the compiler cannot keep ist[NT] across stores to tab
        for k in range(c):
            base = f[k] * n_act
            if kind == REPLACE:
                for b in range(n_act):
                    s = base + b
                    if b == a:
                        _fold(tab, d, beta, s)
                        tab[s, Z] = inv_p
                        if flag[s] == 0:
                            flag[s] = 1
                            lst[nt] = s
                            nt += 1
                    elif tab[s, Z] != 0.0:
                        _fold(tab, d, beta, s)
                        tab[s, Z] = 0.0
            else:
                s = base + a
                _fold(tab, d, beta, s)
                tab[s, Z] += inv_p
                if flag[s] == 0:
                    flag[s] = 1
                    lst[nt] = s
                    nt += 1
        ist[NT] = nt
        fs[D] += delta * p
    fs[RET] += reward
    ist[T] += 1
    ist[PENDING] = 0
    if ended:
        _clear_traces(tab, lst, flag, fs, ist, prm)
        ist[TRIALS] += 1
    else:
        for k in range(c):
            f[k] = feat[1, k]
        ist[A_CUR] = ist[A_NEXT]
        fs[QSA] = fs[QN]
    return delta


@njit(cache=True, inline="always")
def _diverged(tab, lst, flag, fs, ist, prm, reward, delta):
    """The end of :func:`learn` at a divergence: the step counts, its update is not applied."""
    ist[DIV] = 1
    fs[RET] += reward
    ist[T] += 1
    ist[PENDING] = 0
    _clear_traces(tab, lst, flag, fs, ist, prm)
    ist[TRIALS] += 1
    return delta


@njit(cache=True)
def abort_trial(tab, lst, flag, fs, ist, prm):
    """End the trial without learning from the pending transition (plant lost)."""
    _clear_traces(tab, lst, flag, fs, ist, prm)
    ist[PENDING] = 0
    ist[A_NEXT] = -1


@njit(cache=True)
def true_weights(tab, fs, prm, out):
    """Write every slot's up-to-date weight into ``out`` (float64[slots])."""
    d = fs[D]
    beta = prm[BETA]
    for s in range(tab.shape[0]):
        out[s] = _true_w(tab, d, beta, s)


# ----------------------------------------------------------------------------- Python face


#: Bytes per weight-table slot (one tile × one action): the weight/trace table (3 float64),
#: the step each slot was last brought up to date (int64) and a flag (uint8).
SLOT_BYTES = 3 * 8 + 8 + 1


def physical_memory() -> int:
    """This machine's physical memory in bytes (0 if it cannot be told)."""
    try:
        return int(os.sysconf("SC_PHYS_PAGES")) * int(os.sysconf("SC_PAGE_SIZE"))
    except (ValueError, OSError, AttributeError):
        return 0


def check_table_memory(table_size: int, n_actions: int, copies: int = 1) -> int:
    """Refuse, before allocating, a weight table that cannot fit in this machine's memory.

    ``copies`` tables are held at once (the runner: one per run in flight). Returns the
    bytes needed; :class:`ConfigError` (one line, with the sizes and the way out) if they
    exceed the physical memory.
    """
    need = int(table_size) * int(n_actions) * SLOT_BYTES * max(1, int(copies))
    have = physical_memory()
    if have and need > have:
        raise ConfigError(
            f"agent.tiles = {table_size} tiles x {n_actions} actions x {max(1, int(copies))} table(s) needs "
            f"{need / 2**30:.1f} GiB; this machine has {have / 2**30:.1f} GiB (fewer tilings or intervals, "
            "or hash_size to bound the table)")
    return need


class AgentMemory:
    """The arrays of one run's learner, and thin Python calls into the kernel.

    This is what the learner node drives (one call to :meth:`decide` and one to
    :meth:`learn` per step); the batched runner allocates the same arrays per run inside
    its compiled loop and calls the same functions.
    """

    def __init__(self, cfg: AgentConfig, n_actions: int, rng: np.ndarray) -> None:
        self.cfg = cfg
        self.coder = TileCoder(cfg.tiles)
        self.n_actions = int(n_actions)
        c = self.coder.n_tilings
        check_table_memory(self.coder.size, self.n_actions)
        slots = self.coder.size * self.n_actions
        self.tab = np.zeros((slots, 3))
        self.lst = np.zeros(slots, dtype=np.int64)
        self.flag = np.zeros(slots, dtype=np.uint8)
        self.feat = np.zeros((2, c), dtype=np.int64)
        self.fs = np.zeros(NFS)
        self.fs[P] = 1.0
        self.ist = np.zeros(NIS, dtype=np.int64)
        self.ist[N_ACT] = self.n_actions
        self.prm = agent_params(cfg, c)
        self.rng = rng
        init_weights(self.tab, self.prm)

    def _args(self) -> tuple:
        return (self.tab, self.lst, self.flag, self.feat, self.fs, self.ist, self.prm, self.rng)

    def begin_trial(self, x: np.ndarray, greedy: bool = False) -> int:
        """Start a trial at state ``x``; return the first action."""
        c = self.coder
        return int(begin_trial(*self._args(), c.ti, c.tf, c.hash_size, x, greedy))

    def decide(self, x: np.ndarray, terminal: bool, greedy: bool = False) -> int:
        """Choose a' at s' (``-1`` if terminal); call :meth:`learn` next."""
        c = self.coder
        return int(decide(*self._args(), c.ti, c.tf, c.hash_size, x, terminal, greedy))

    def replay_begin(self, feats: np.ndarray, a: int) -> None:
        """Start a trial from logged features and action (no random draw)."""
        replay_begin(*self._args()[:7], np.asarray(feats, dtype=np.int64), int(a))

    def replay_decide(self, feats: np.ndarray | None, a: int, terminal: bool) -> None:
        """Set a logged (F', a') for the next :meth:`learn`; ``feats`` unused if terminal."""
        f = self.feat[1] if feats is None else np.asarray(feats, dtype=np.int64)
        replay_decide(*self._args()[:7], f, int(a), bool(terminal))

    def set_taken_action(self, a: int) -> None:
        """Say that the plant applied ``a`` at s (real-time plants may apply another action).

        Must come between :meth:`decide` and :meth:`learn`; the update is then for (s, a).
        """
        if not 0 <= int(a) < self.n_actions:
            raise ValueError(f"action {a!r} is not in range({self.n_actions})")
        if int(a) != self.ist[A_CUR] and self.prm[STALE] != 0.0:
            # No estimate of that action from before the previous update was kept (only the
            # chosen one's): the fresh value is the one there is.
            self.fs[QSA] = _q(self.tab, self.fs, self.prm, self.feat[0], self.n_actions, int(a))
        self.ist[A_CUR] = int(a)

    def freeze(self) -> None:
        """Evaluation mode: α = 0, so :meth:`learn` leaves every weight as it is."""
        self.prm[ALPHA] = 0.0
        self.prm[BETA] = 0.0

    def learn(self, reward: float, ended: bool) -> float:
        """Learn from the transition :meth:`decide` completed; return the TD error."""
        return float(learn(self.tab, self.lst, self.flag, self.feat, self.fs, self.ist, self.prm, reward, ended))

    def abort_trial(self) -> None:
        """End the current trial with no update for the pending transition."""
        abort_trial(self.tab, self.lst, self.flag, self.fs, self.ist, self.prm)

    def weights(self) -> np.ndarray:
        """Up-to-date weights as ``float64[table_size, n_actions]``."""
        out = np.empty(self.tab.shape[0])
        true_weights(self.tab, self.fs, self.prm, out)
        return out.reshape(-1, self.n_actions)

    def set_weights(self, w: np.ndarray) -> None:
        """Load weights (``float64[table_size, n_actions]``); traces are cleared."""
        w = np.asarray(w, dtype=np.float64)
        if w.shape != (self.coder.size, self.n_actions):
            raise ValueError(f"weights of shape {w.shape}; this agent needs {(self.coder.size, self.n_actions)}")
        self.abort_trial()
        self.tab[:, W] = w.ravel()

    def q_values(self, x: np.ndarray) -> np.ndarray:
        """Q(x, b) for every action b with the current weights."""
        feats = self.coder.tiles(x)
        out = np.empty(self.n_actions)
        q_values(self.tab, self.fs, self.prm, feats, self.n_actions, out)
        return out

    @property
    def diverged(self) -> bool:
        """A TD error or weight became inf/NaN: the last trial ended there (see "Divergence")."""
        return bool(self.ist[DIV])

    @property
    def step_in_trial(self) -> int:
        """Steps taken in the current trial."""
        return int(self.ist[T])

    @property
    def trial_return(self) -> float:
        """Sum of rewards so far in the current trial."""
        return float(self.fs[RET])
