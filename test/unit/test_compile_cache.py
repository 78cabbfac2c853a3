"""Compiled code never runs stale: an edit to a kernel function reaches the runner's cached loop.

numba's ``cache=True`` checks only the file of the function it loads; the runner's loop
(``runner.py``) inlines kernel functions (``core/kernel.py``), so without
:mod:`sutton_rl.compile_cache` an edited kernel kept running in its old form. The test
works on a copy of the packages (the checkout is never touched) with a cache directory of
its own: run, edit a compiled kernel function, run, restore, run.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]

_CHILD = """
import json
from sutton_rl import compile_cache
from sutton_rl.experiment import load_experiment
from sutton_rl.runner import run
exp = load_experiment({config!r}, 'figure6')
res = run(exp.task, exp.agent, 3, [11])
print(json.dumps({{'steps': res.steps.tolist(), 'cache': compile_cache.configure()}}))
"""

#: A compiled kernel function the runner's loop calls, and an edit that changes its values.
_ORIGINAL = "        q += _true_w(tab, d, beta, feats[k] * n_act + a)\n    return q * prm[VSCALE]\n"
_EDITED = "        q += _true_w(tab, d, beta, feats[k] * n_act + a)\n    return q * prm[VSCALE] - 1.0\n"


def _run(copy: Path, cache: Path) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("NUMBA_CACHE_DIR", "_SUTTON_RL_NUMBA_CACHE")}
    env.update(PYTHONPATH=str(copy), SUTTON_RL_CACHE_DIR=str(cache))
    proc = subprocess.run([sys.executable, "-c", _CHILD.format(config=str(copy / "config" / "mountain_car.yaml"))],
                          cwd=copy, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


@pytest.mark.slow  # three cold numba compiles of the runner: ~21 s
def test_an_edited_kernel_function_reaches_the_runner(tmp_path):
    copy = tmp_path / "repo"
    for name in ("sutton_rl", "sutton_rl_env", "config"):
        shutil.copytree(ROOT / name, copy / name, ignore=shutil.ignore_patterns("__pycache__", "*.nbi", "*.nbc"))
    kernel = copy / "sutton_rl" / "core" / "kernel.py"
    source = kernel.read_text()
    assert source.count(_ORIGINAL) == 1, "the kernel function the test edits has changed: update _ORIGINAL"
    cache = tmp_path / "cache"

    first = _run(copy, cache)
    kernel.write_text(source.replace(_ORIGINAL, _EDITED))
    edited = _run(copy, cache)
    kernel.write_text(source)
    again = _run(copy, cache)

    assert edited["steps"] != first["steps"], "the runner ran the cached, unedited kernel"
    assert again["steps"] == first["steps"]
    # One cache directory per version of the compiled sources; going back reuses the first.
    assert again["cache"] == first["cache"] != edited["cache"]
    assert sorted(p.name for p in cache.iterdir()) == sorted({Path(first["cache"]).name, Path(edited["cache"]).name})


def test_a_cache_directory_the_user_set_is_kept(monkeypatch):
    from sutton_rl import compile_cache

    monkeypatch.setenv("NUMBA_CACHE_DIR", "/somewhere/of/mine")
    monkeypatch.delenv("_SUTTON_RL_NUMBA_CACHE", raising=False)
    assert compile_cache.configure() is None
    assert os.environ["NUMBA_CACHE_DIR"] == "/somewhere/of/mine"


def test_the_hash_covers_every_compiled_module():
    from sutton_rl import compile_cache

    names = {p.relative_to(ROOT).as_posix() for p in compile_cache.compiled_sources()}
    for must in ("sutton_rl/core/kernel.py", "sutton_rl/core/tiles.py", "sutton_rl/core/rng.py",
                 "sutton_rl/runner.py", "sutton_rl_env/kernels.py", "sutton_rl_env/mountain_car.py"):
        assert must in names
