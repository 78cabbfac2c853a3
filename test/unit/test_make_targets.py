"""The Makefile's test targets: ``make test`` runs every test, ``make test-fast`` all but the
DDS, Ray cluster and slow ones, and each slow test is named in ``make help`` (issue 17).

Read from the files (the Makefile's recipes and help, the tests' ``pytest.mark.slow``), not by
running make: a recipe that dropped a layer or a slow test nobody named fails here in a second.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
MAKEFILE = (ROOT / "Makefile").read_text(encoding="utf-8")


def _help() -> str:
    """What ``make help`` prints (``sed -n 's/^#   //p' Makefile``)."""
    return "\n".join(line[4:] for line in MAKEFILE.splitlines() if line.startswith("#   "))


def _recipe(target: str) -> str:
    m = re.search(rf"^{re.escape(target)}:[^\n]*\n((?:\t[^\n]*\n)+)", MAKEFILE, re.M)
    assert m, f"no recipe for {target}"
    return m.group(1)


def _is_slow_mark(node: ast.AST) -> bool:
    return isinstance(node, ast.Attribute) and node.attr == "slow" and \
        isinstance(node.value, ast.Attribute) and node.value.attr == "mark"


def _slow_tests() -> list[str]:
    """``test/.../file.py::test_name`` of every test marked slow (itself, or one of its parameters)."""
    found = []
    for path in sorted((ROOT / "test").rglob("test_*.py")):
        tree = ast.parse(path.read_text(encoding="utf-8"))
        module_slow = any(isinstance(n, ast.Assign) and any(getattr(t, "id", "") == "pytestmark" for t in n.targets)
                          and any(_is_slow_mark(x) for x in ast.walk(n.value)) for n in tree.body)
        for node in ast.walk(tree):
            if isinstance(node, ast.FunctionDef) and node.name.startswith("test"):
                if module_slow or any(_is_slow_mark(x) for d in node.decorator_list for x in ast.walk(d)):
                    found.append(f"{path.relative_to(ROOT).as_posix()}::{node.name}")
    return found


def test_every_slow_test_is_named_in_make_help():
    slow = _slow_tests()
    assert slow, "no test is marked slow: then make help should name none (and this test can go)"
    text = _help()
    unnamed = [name for name in slow if name not in text]
    assert not unnamed, f"slow tests that make help does not name (make test-fast leaves them out): {unnamed}"


def test_make_help_names_no_test_that_is_not_slow():
    named = set(re.findall(r"(test/[\w/]+\.py::\w+)", _help()))
    assert named == set(_slow_tests()), named ^ set(_slow_tests())


def test_make_test_runs_every_test_in_two_passes_and_test_fast_leaves_out_dds_cluster_and_slow():
    full, fast = _recipe("test"), _recipe("test-fast")
    # Two passes whose markers split the suite: nothing is in both, nothing in neither.
    assert re.findall(r'\$\(PYTEST\) -q test -m "([^"]*)"', full) == ["not dds and not cluster", "dds or cluster"], full
    assert "-n $(TEST_JOBS)" in full.split("dds or cluster")[0] and full.count("$(PYTEST_ARGS)") == 2, full
    m = re.search(r'-m "([^"]*)"', fast)
    assert m and set(re.findall(r"not (\w+)", m.group(1))) == {"dds", "cluster", "slow"}, fast
    assert "-n $(FAST_JOBS)" in fast and "--dist loadgroup" in fast, fast


def test_the_slow_marker_is_registered():
    text = (ROOT / "pyproject.toml").read_text(encoding="utf-8")
    assert re.search(r'^\s*"slow: ', text, re.M), "pyproject.toml registers no 'slow' marker"
