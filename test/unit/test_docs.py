"""The documentation says what the code does: contract tables, parameters, links, layout.

* The topic tables of ``README.md`` and ``docs/TOPICS.md`` equal
  :func:`sutton_rl.contract.topics_table` (name, type, QoS wording, publisher or server) and
  their code tables equal :func:`sutton_rl.contract.codes_table`; every QoS phrase in their
  prose names a profile the contract really offers.
* The README lists exactly the parameters the learner and plant nodes declare.
* Every link and every repository path or ``sutton_rl`` dotted name in ``README.md`` and
  ``docs/*.md`` exists, and nothing refers to files outside the repository.
* The README's Layout section names every package and module of ``sutton_rl/`` and
  ``sutton_rl_env/`` (the tracked ones, in a git checkout) and nothing else.

Everything is read from the sources (``ast``, file system), so no ROS is needed.  On a
failure the message shows what the docs should say (e.g. the contract's table rows).
"""

from __future__ import annotations

import ast
import re
import subprocess
from pathlib import Path

import pytest

from sutton_rl import contract
from sutton_rl.learner import PARAMETER_DOCS

ROOT = Path(__file__).resolve().parents[2]
README = ROOT / "README.md"
TOPICS = ROOT / "docs" / "TOPICS.md"
DOCS = sorted((ROOT / "docs").glob("*.md")) + sorted((ROOT / "docs").glob("*/README.md"))
#: Documents whose links, paths and names are checked.
CHECKED_DOCS = [README, *DOCS]
#: The packages the README's Layout section must cover.
LAYOUT_PACKAGES = ("sutton_rl", "sutton_rl_env")
#: Top-level folders whose paths the docs may name (as `folder/...`).
REPO_FOLDERS = ("sutton_rl", "sutton_rl_env", "config", "launch", "test", "tools", "benchmarks", "docs",
                "ros_exec", "resource")


def _rel(path: Path) -> str:
    return str(path.relative_to(ROOT))


# ----------------------------------------------------------------------------- markdown


def _strip_code_blocks(text: str) -> str:
    """``text`` with fenced code blocks blanked (line count kept, so tables stay apart)."""
    out, fenced = [], False
    for line in text.splitlines():
        if line.lstrip().startswith("```"):
            fenced = not fenced
            out.append("")
        else:
            out.append("" if fenced else line)
    return "\n".join(out)


def _cells(line: str) -> list[str]:
    """The cells of one markdown table row (``\\|`` is a literal bar, as GitHub renders it)."""
    body = line.strip()
    body = body[1:] if body.startswith("|") else body
    body = body[:-1] if body.endswith("|") and not body.endswith("\\|") else body
    return [c.replace("\\|", "|").strip() for c in re.split(r"(?<!\\)\|", body)]


def _plain(cell: str) -> str:
    """A cell as text: no backticks or emphasis, single spaces."""
    return " ".join(cell.replace("`", "").replace("**", "").split())


def tables(text: str) -> list[tuple[list[str], list[list[str]]]]:
    """``(header, rows)`` of every markdown table in ``text`` outside code blocks."""
    found, block = [], []
    for line in [*_strip_code_blocks(text).splitlines(), ""]:
        if line.lstrip().startswith("|"):
            block.append(line)
            continue
        if len(block) >= 2 and re.fullmatch(r"[\s|:-]+", block[1]):
            found.append((_cells(block[0]), [_cells(b) for b in block[2:]]))
        block = []
    return found


def table_with_header(path: Path, *first: str) -> list[list[str]]:
    """The rows of the one table in ``path`` whose header starts with the cells ``first``."""
    want = [f.lower() for f in first]
    hits = [rows for header, rows in tables(path.read_text(encoding="utf-8"))
            if [_plain(h).lower() for h in header[: len(want)]] == want]
    assert len(hits) == 1, f"{_rel(path)}: expected one table with header {' | '.join(first)} ..., found {len(hits)}"
    return hits[0]


def section(path: Path, title: str) -> str:
    """The text of the markdown section whose heading is ``title`` (up to the next heading)."""
    text = path.read_text(encoding="utf-8")
    m = re.search(rf"^(#+) {re.escape(title)}\s*$", text, flags=re.M)
    assert m, f"{_rel(path)} has no section '{title}'"
    level = len(m.group(1))
    end = re.search(rf"^#{{1,{level}}} ", text[m.end():], flags=re.M)
    return text[m.end(): m.end() + end.start()] if end else text[m.end():]


# ----------------------------------------------------------------------------- contract tables


def _topic_rows_markdown() -> str:
    """The contract's rows as the docs' table should start them (shown on a failure)."""
    return "\n".join(f"| `{n}` | `{t.replace(' (service)', '')}`{' (service)' if 'service' in t else ''} | {q} | {p} |"
                     for n, t, q, p in contract.topics_table())


@pytest.mark.parametrize("doc", [README, TOPICS], ids=_rel)
def test_topic_table_equals_the_contract(doc: Path) -> None:
    rows = table_with_header(doc, "name", "type", "QoS")
    got = [tuple(_plain(c) for c in r[:4]) for r in rows]
    want = [tuple(r) for r in contract.topics_table()]
    assert got == want, f"{_rel(doc)}: the topic table must start with these rows:\n{_topic_rows_markdown()}"


def test_timing_constants_named_in_the_docs_have_the_contracts_values() -> None:
    """Wherever a doc writes "`NAME` (N s", N is the contract's value of NAME."""
    found = 0
    for doc in CHECKED_DOCS:
        for name, value in re.findall(r"`([A-Z][A-Z0-9_]*_S)` \(([0-9.]+) s\b", doc.read_text()):
            assert hasattr(contract, name), f"{_rel(doc)}: {name} is not in sutton_rl.contract"
            assert float(value) == getattr(contract, name), (
                f"{_rel(doc)}: says {name} is {value} s; the contract says {getattr(contract, name)}")
            found += 1
    assert found, "no doc names a timing constant as \"`NAME` (N s\" (docs/TOPICS.md did, DISCOVERY_SETTLE_S)"


@pytest.mark.parametrize("doc", [README, TOPICS], ids=_rel)
def test_trial_summary_fields_equal_the_contract(doc: Path) -> None:
    row = next(r for r in table_with_header(doc, "name", "type", "QoS") if _plain(r[0]) == contract.TRIAL_SUMMARY)
    m = re.search(r"`\[([^\]`]*)\]`", row[4])
    assert m, f"{_rel(doc)}: the trial_summary row does not list its fields as `[...]`"
    assert [f.strip() for f in m.group(1).split(",")] == list(contract.SUMMARY_FIELDS)


@pytest.mark.parametrize("doc", [README, TOPICS], ids=_rel)
def test_code_table_equals_the_contract(doc: Path) -> None:
    rows = table_with_header(doc, "field", "code", "name")
    got: dict[str, dict[int, str]] = {}
    for r in rows:
        field, code, name = (_plain(c) for c in r[:3])
        assert code.lstrip("-").isdigit(), f"{_rel(doc)}: code {code!r} of {field} is not an integer"
        assert int(code) not in got.setdefault(field, {}), f"{_rel(doc)}: {field} {code} listed twice"
        got[field][int(code)] = name
    want = {f: dict(codes) for f, codes in contract.codes_table().items()}
    assert got == want


@pytest.mark.parametrize("doc", [README, TOPICS], ids=_rel)
def test_qos_phrases_name_profiles_the_contract_offers(doc: Path) -> None:
    """Prose like "transient local, keep last 100" must match some topic's real profile."""
    offered = {t.qos.describe().split(", ", 1)[1] for t in contract.TOPICS.values()}
    text = " ".join(doc.read_text(encoding="utf-8").split())
    said = {f"{d}, keep last {n}" for d, n in re.findall(r"(volatile|transient local),\s+(?:keep\s+)?last\s+(\d+)", text)}
    assert said, f"{_rel(doc)} states no QoS"
    wrong = sorted(said - offered)
    assert not wrong, f"{_rel(doc)} names QoS the contract does not offer: {wrong}; offered: {sorted(offered)}"


# ----------------------------------------------------------------------------- node parameters


def _backticked(text: str) -> set[str]:
    return set(re.findall(r"`([^`]+)`", text))


def _parameter_names(text: str) -> set[str]:
    """The backticked parameter names of a paragraph (identifiers, and ``plant.<field>``)."""
    return {t for t in _backticked(text) if re.fullmatch(r"[a-z_][a-z0-9_]*|plant\.<field>", t)}


def _paragraph(path: Path, lead: str) -> str:
    """The paragraph of ``path`` that starts with ``lead``."""
    text = _strip_code_blocks(path.read_text(encoding="utf-8"))
    for para in re.split(r"\n\s*\n", text):
        if para.lstrip().startswith(lead):
            return para
    raise AssertionError(f"{_rel(path)} has no paragraph starting with {lead!r}")


def _source(rel: str) -> ast.Module:
    return ast.parse((ROOT / rel).read_text(encoding="utf-8"))


def _declared_literals(tree: ast.Module) -> set[str]:
    """The names of ``declare_parameter("name", ...)`` and ``declare(node, "name", ...)`` calls
    (:func:`sutton_rl.ros.params.declare`) with a literal name."""
    out = set()
    for node in ast.walk(tree):
        if not isinstance(node, ast.Call):
            continue
        if isinstance(node.func, ast.Attribute) and node.func.attr == "declare_parameter" and node.args:
            arg = node.args[0]
        elif isinstance(node.func, ast.Name) and node.func.id == "declare" and len(node.args) > 1:
            arg = node.args[1]
        else:
            continue
        if isinstance(arg, ast.Constant) and isinstance(arg.value, str):
            out.add(arg.value)
    return out


def learner_parameters() -> set[str]:
    """What the learner node declares: its own literals, PARAMETER_DOCS and the node options."""
    tree = _source("sutton_rl/ros/learner_params.py")
    names = set(PARAMETER_DOCS) | _declared_literals(tree)
    for node in ast.walk(tree):
        if isinstance(node, (ast.Assign, ast.AnnAssign)) and isinstance(node.value, ast.Dict):
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            if any(isinstance(t, ast.Name) and t.id == "NODE_OPTIONS" for t in targets):
                names |= {k.value for k in node.value.keys if isinstance(k, ast.Constant)}
    assert {"config_file", "autostart"} <= names, "sutton_rl/ros/learner_params.py: parameter declarations not found"
    return names


def plant_parameters() -> set[str]:
    """The plant program's parameters: ``PlantNodeConfig``'s fields (``plant`` is ``plant.<field>``),
    the literals the plant node declares, and those of the Gymnasium plant node it dispatches to."""
    tree = _source("sutton_rl/ros/plant.py")
    names = _declared_literals(tree)
    gym = ROOT / "sutton_rl" / "ros" / "gym_plant.py"
    if gym.exists():
        names |= _declared_literals(ast.parse(gym.read_text(encoding="utf-8")))
    for node in ast.walk(_source("sutton_rl/plant.py")):
        if isinstance(node, ast.ClassDef) and node.name == "PlantNodeConfig":
            fields = {s.target.id for s in node.body if isinstance(s, ast.AnnAssign) and isinstance(s.target, ast.Name)}
            return fields | names
    raise AssertionError("sutton_rl/plant.py: class PlantNodeConfig not found")


def test_readme_lists_the_learner_parameters() -> None:
    said = _parameter_names(_paragraph(README, "**Learner parameters**"))
    want = learner_parameters()
    assert said == want, f"README learner parameters: missing {sorted(want - said)}, not declared {sorted(said - want)}"


def test_readme_lists_the_plant_parameters() -> None:
    said = {"plant" if s == "plant.<field>" else s for s in _parameter_names(_paragraph(README, "**Plant parameters**"))}
    want = plant_parameters()
    assert said == want, f"README plant parameters: missing {sorted(want - said)}, not declared {sorted(said - want)}"


# ----------------------------------------------------------------------------- links and paths


def _links(text: str) -> list[str]:
    return re.findall(r"\]\(([^)\s]+)\)", _strip_code_blocks(text))


def anchors(path: Path) -> set[str]:
    """The heading anchors of a markdown file, as GitHub makes them."""
    out = set()
    for title in re.findall(r"^#+ (.+?)\s*$", _strip_code_blocks(path.read_text(encoding="utf-8")), flags=re.M):
        out.add(re.sub(r"[^\w\- ]", "", title.strip().lower()).replace(" ", "-"))
    return out


@pytest.mark.parametrize("doc", CHECKED_DOCS, ids=_rel)
def test_links_resolve_inside_the_repository(doc: Path) -> None:
    broken = []
    for target in _links(doc.read_text(encoding="utf-8")):
        if re.match(r"[a-z]+:", target):
            continue  # a URL
        file, _, anchor = target.partition("#")
        path = (doc.parent / file).resolve() if file else doc
        if not path.is_relative_to(ROOT) or not path.exists():
            broken.append(target)
        elif anchor and path.suffix == ".md" and anchor not in anchors(path):
            broken.append(target)
    assert not broken, f"{_rel(doc)}: links to nothing in the repository: {broken}"


def test_readme_doc_links_exist() -> None:
    text = README.read_text(encoding="utf-8")
    named = set(re.findall(r"docs/[\w./-]*\w", text))
    assert {"docs/TOPICS.md", "docs/PAPER.md", "docs/BENCHMARKS.md", "docs/RECORDING.md"} <= named
    missing = sorted(n for n in named if not (ROOT / n).exists())
    assert not missing, f"README names docs that do not exist: {missing}"


def _outside_patterns() -> re.Pattern[str]:
    # Built from pieces so that this file does not match itself.
    return re.compile("|".join([r"\.\./" + "shared", "PAPER" + "_NOTES", r"/work/" + "shared"]))


def test_nothing_refers_to_files_outside_the_repository() -> None:
    pattern = _outside_patterns()
    files = [f for f in sorted(ROOT.iterdir()) if f.is_file()]  # README, Makefile, setup.py, ...
    files += [f for f in sorted((ROOT / ".ci").rglob("*")) if f.is_file()]
    for folder in REPO_FOLDERS:
        for ext in ("*.py", "*.yaml", "*.md", "*.txt"):
            files += sorted((ROOT / folder).rglob(ext))
    hits = []
    for f in dict.fromkeys(files):
        for no, line in enumerate(f.read_text(encoding="utf-8", errors="replace").splitlines(), 1):
            if pattern.search(line):
                hits.append(f"{_rel(f)}:{no}: {line.strip()[:80]}")
    assert not hits, "references to files outside the repository (use docs/PAPER.md):\n" + "\n".join(hits)


_PATH = re.compile(rf"^(?:{'|'.join(REPO_FOLDERS)})/[\w./*-]*$")


@pytest.mark.parametrize("doc", CHECKED_DOCS, ids=_rel)
def test_repository_paths_in_docs_exist(doc: Path) -> None:
    """Every `folder/file` in backticks names a file or folder of the checkout (globs allowed)."""
    missing = []
    words = {w.rstrip(".,:;") for t in _backticked(_strip_code_blocks(doc.read_text(encoding="utf-8")))
             for w in t.split()}
    for token in sorted(words):
        if not _PATH.match(token):
            continue
        if "*" in token:
            if not list(ROOT.glob(token)):
                missing.append(token)
        elif not (ROOT / token).exists():
            missing.append(token)
    assert not missing, f"{_rel(doc)} names paths that do not exist: {missing}"


def _module_names(path: Path) -> set[str]:
    """Top-level names a module defines (functions, classes, assignments, imports)."""
    names: set[str] = set()
    for node in ast.parse(path.read_text(encoding="utf-8")).body:
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            names.add(node.name)
        elif isinstance(node, ast.Assign):
            for t in node.targets:
                for n in ast.walk(t):
                    if isinstance(n, ast.Name):
                        names.add(n.id)
        elif isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            names.add(node.target.id)
        elif isinstance(node, (ast.Import, ast.ImportFrom)):
            names |= {(a.asname or a.name).split(".")[0] for a in node.names}
    return names


def dotted_name_exists(dotted: str) -> bool:
    """Whether ``a.b.c`` is a package/module of the checkout, or a top-level name of one."""
    parts = dotted.split(".")
    base = ROOT
    for i, part in enumerate(parts):
        if (base / part / "__init__.py").exists():
            base = base / part
            continue
        if (base / f"{part}.py").exists():
            if i + 1 == len(parts):
                return True
            return parts[i + 1] in _module_names(base / f"{part}.py")
        if i == 0:
            return False
        return part in _module_names(base / "__init__.py")
    return True


def names_the_code_writes() -> set[str]:
    """Dotted ``sutton_rl...`` strings in the sources (e.g. the MCAP metadata record ``sutton_rl.run``)."""
    found = set()
    for pkg in LAYOUT_PACKAGES:
        for f in (ROOT / pkg).rglob("*.py"):
            found |= set(re.findall(r"[\"']((?:sutton_rl|sutton_rl_env)(?:\.\w+)+)[\"']", f.read_text(encoding="utf-8")))
    return found


@pytest.mark.parametrize("doc", CHECKED_DOCS, ids=_rel)
def test_dotted_names_in_docs_exist(doc: Path) -> None:
    """A dotted name is a module or a module's top-level name, or a string the code writes."""
    text = _strip_code_blocks(doc.read_text(encoding="utf-8"))
    names = set()
    for token in _backticked(text):
        names |= set(re.findall(r"\bsutton_rl(?:_env)?(?:\.\w+)+", token))
    written = names_the_code_writes()
    missing = sorted(n for n in names if not dotted_name_exists(n) and n not in written)
    assert not missing, f"{_rel(doc)} names modules or functions that do not exist: {missing}"


# ----------------------------------------------------------------------------- layout


def layout_tree() -> set[str]:
    """The paths named by the README's Layout tree (``pkg/``, ``pkg/sub/``, ``pkg/mod.py``)."""
    block = re.search(r"```[^\n]*\n(.*?)```", section(README, "Layout"), flags=re.S)
    assert block, "README's Layout section has no tree (a fenced code block)"
    stack: list[tuple[int, str]] = []
    paths = set()
    for line in block.group(1).splitlines():
        m = re.search(r"[\w.]+/?", line)
        if not m or not re.fullmatch(r"[\w]+/|[\w]+\.py", m.group(0)):
            continue
        col, name = m.start(), m.group(0)
        while stack and stack[-1][0] >= col:
            stack.pop()
        path = (stack[-1][1] if stack else "") + name
        paths.add(path)
        if name.endswith("/"):
            stack.append((col, path))
    return paths


def _package_files() -> list[Path]:
    """The ``.py`` files of the layout packages: the tracked ones in a git checkout, else all on disk.

    Tracked files are the repository's tree (a clone has exactly those); a module being
    written and not yet added to git does not count until it is.
    """
    try:
        out = subprocess.run(["git", "ls-files", "--cached", "--", *LAYOUT_PACKAGES], cwd=ROOT,
                             capture_output=True, text=True, check=True, timeout=30).stdout.split()
        files = [ROOT / f for f in out if f.endswith(".py") and (ROOT / f).exists()]
        if files:
            return files
    except (OSError, subprocess.SubprocessError):
        pass
    return [f for pkg in LAYOUT_PACKAGES for f in (ROOT / pkg).rglob("*.py")]


def tree_on_disk() -> set[str]:
    """Packages (``pkg/``, ``pkg/sub/``) and modules (``pkg/mod.py``) of the layout packages."""
    paths = set()
    for f in _package_files():
        rel = f.relative_to(ROOT)
        if "__pycache__" in rel.parts:
            continue
        paths |= {"/".join(rel.parts[: i + 1]) + "/" for i in range(len(rel.parts) - 1)}
        if f.name != "__init__.py":
            paths.add(str(rel))
    return paths


def test_readme_layout_matches_the_tree() -> None:
    said, real = layout_tree(), tree_on_disk()
    assert said == real, (f"README Layout: missing {sorted(real - said)}, "
                          f"not in the tree {sorted(said - real)}")
