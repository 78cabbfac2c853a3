"""The documentation says what the code does: contract tables, parameters, links, layout, the README.

* The topic table of ``docs/TOPICS.md`` equals :func:`sutton_rl.contract.topics_table` (name,
  type, QoS wording, publisher or server) and its code table equals
  :func:`sutton_rl.contract.codes_table`; every QoS phrase in its prose names a profile the
  contract really offers.
* ``docs/REFERENCE.md`` lists exactly the parameters the learner and plant nodes declare.
* Every link and every repository path or ``sutton_rl`` dotted name in ``README.md`` and
  ``docs/*.md`` exists, and nothing refers to files outside the repository.
* ``docs/LAYOUT.md``'s tree names every package and module of ``sutton_rl/`` and
  ``sutton_rl_env/`` (the tracked ones, in a git checkout) and nothing else.
* The README stays a five-minute page (at most 200 lines and 1,700 words), every doc is
  reachable from it by links, and every command in it names a real make target, program,
  launch file, option, parameter and file.

Everything is read from the sources (``ast``, file system), so no ROS is needed.  On a
failure the message shows what the docs should say (e.g. the contract's table rows).
"""

from __future__ import annotations

import ast
import re
import shlex
import subprocess
from pathlib import Path

import pytest

from sutton_rl import contract
from sutton_rl.apps.cli import COMMANDS
from sutton_rl.learner import PARAMETER_DOCS

ROOT = Path(__file__).resolve().parents[2]
README = ROOT / "README.md"
TOPICS = ROOT / "docs" / "TOPICS.md"
#: Where the node programs' parameters are listed.
REFERENCE = ROOT / "docs" / "REFERENCE.md"
#: Where the module layout tree is (its section "The tree").
LAYOUT = ROOT / "docs" / "LAYOUT.md"
#: Documents whose topic and code tables must equal the contract's.
CONTRACT_DOCS = [TOPICS]
#: The README's budget: a newcomer reads it in five minutes (``wc -l -w README.md``).
README_MAX_LINES = 200
README_MAX_WORDS = 1700
DOCS = sorted((ROOT / "docs").glob("*.md")) + sorted((ROOT / "docs").glob("*/README.md"))
#: Documents whose links, paths and names are checked.
CHECKED_DOCS = [README, *DOCS]
#: The packages the layout tree must cover.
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


@pytest.mark.parametrize("doc", CONTRACT_DOCS, ids=_rel)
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


@pytest.mark.parametrize("doc", CONTRACT_DOCS, ids=_rel)
def test_trial_summary_fields_equal_the_contract(doc: Path) -> None:
    row = next(r for r in table_with_header(doc, "name", "type", "QoS") if _plain(r[0]) == contract.TRIAL_SUMMARY)
    m = re.search(r"`\[([^\]`]*)\]`", row[4])
    assert m, f"{_rel(doc)}: the trial_summary row does not list its fields as `[...]`"
    assert [f.strip() for f in m.group(1).split(",")] == list(contract.SUMMARY_FIELDS)


@pytest.mark.parametrize("doc", CONTRACT_DOCS, ids=_rel)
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


@pytest.mark.parametrize("doc", CONTRACT_DOCS, ids=_rel)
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


def test_reference_lists_the_learner_parameters() -> None:
    said = _parameter_names(_paragraph(REFERENCE, "**Learner parameters**"))
    want = learner_parameters()
    assert said == want, (f"{_rel(REFERENCE)} learner parameters: missing {sorted(want - said)}, "
                          f"not declared {sorted(said - want)}")


def test_reference_lists_the_plant_parameters() -> None:
    said = {"plant" if s == "plant.<field>" else s for s in _parameter_names(_paragraph(REFERENCE, "**Plant parameters**"))}
    want = plant_parameters()
    assert said == want, (f"{_rel(REFERENCE)} plant parameters: missing {sorted(want - said)}, "
                          f"not declared {sorted(said - want)}")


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
    assert {"docs/TOPICS.md", "docs/PAPER.md", "docs/BENCHMARKS.md", "docs/RECORDING.md", "docs/REFERENCE.md",
            "docs/LAYOUT.md", "docs/SWEEPS.md", "docs/GYMNASIUM.md", "docs/INSTALL.md"} <= named
    missing = sorted(n for n in named if not (ROOT / n).exists())
    assert not missing, f"README names docs that do not exist: {missing}"


def test_every_doc_is_reachable_from_the_readme() -> None:
    """Following links from the README reaches every ``docs/*.md`` (the reference left it for docs/)."""
    seen, todo = {README}, [README]
    while todo:
        doc = todo.pop()
        for target in _links(doc.read_text(encoding="utf-8")):
            file = target.partition("#")[0]
            if not file or re.match(r"[a-z]+:", target):
                continue
            path = (doc.parent / file).resolve()
            if path.suffix == ".md" and path.is_file() and path not in seen:
                seen.add(path)
                todo.append(path)
    unreached = sorted(_rel(d) for d in DOCS if d.resolve() not in seen)
    assert not unreached, f"no chain of links from README.md reaches {unreached}: link them from the README or a doc"


def test_readme_stays_within_its_budget() -> None:
    text = README.read_text(encoding="utf-8")
    lines, words = text.count("\n"), len(text.split())  # as wc -l -w counts them
    assert lines <= README_MAX_LINES and words <= README_MAX_WORDS, (
        f"README.md has {lines} lines and {words} words; its budget is {README_MAX_LINES} lines and "
        f"{README_MAX_WORDS} words: move reference material into docs/*.md and link it")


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
    """The paths named by the layout tree of docs/LAYOUT.md (``pkg/``, ``pkg/sub/``, ``pkg/mod.py``)."""
    block = re.search(r"```[^\n]*\n(.*?)```", section(LAYOUT, "The tree"), flags=re.S)
    assert block, f"{_rel(LAYOUT)}'s section 'The tree' has no tree (a fenced code block)"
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


def test_layout_doc_matches_the_tree() -> None:
    said, real = layout_tree(), tree_on_disk()
    assert said == real, (f"{_rel(LAYOUT)}: missing {sorted(real - said)}, "
                          f"not in the tree {sorted(said - real)}")


# ----------------------------------------------------------------------------- the README's commands


#: ``sutton-rl``'s own options (before a command name).
CLI_OPTIONS = ("--help", "--version", "--list", "--dry-run")


def readme_commands() -> list[str]:
    """The README's command lines: each line of its ``bash`` blocks, and each inline code span
    that starts with ``make ``, ``sutton-rl`` or ``ros2 ``."""
    text = README.read_text(encoding="utf-8")
    lines = [ln for block in re.findall(r"```bash\n(.*?)```", text, flags=re.S) for ln in block.splitlines()]
    spans = re.findall(r"`([^`]+)`", _strip_code_blocks(text).replace("\n", " "))
    lines += [s for s in spans if re.match(r"(make |sutton-rl\b|ros2 )", s)]
    return [ln.strip() for ln in lines if ln.strip() and not ln.strip().startswith("#")]


def make_targets() -> set[str]:
    return set(re.findall(r"^([\w-]+):", (ROOT / "Makefile").read_text(encoding="utf-8"), flags=re.M))


def _module_file(module: str) -> Path:
    return ROOT / (module.replace(".", "/") + ".py")


def _dict_keys(tree: ast.Module, *names: str) -> set[str]:
    """The string keys of the module-level dicts ``names`` (parameter tables)."""
    keys = set()
    for node in tree.body:
        target = node.targets[0] if isinstance(node, ast.Assign) else getattr(node, "target", None)
        if isinstance(target, ast.Name) and target.id in names and isinstance(node.value, ast.Dict):
            keys |= {k.value for k in node.value.keys if isinstance(k, ast.Constant) and isinstance(k.value, str)}
    return keys


def program_parameters(command: str) -> set[str]:
    """The ROS parameters of a ``sutton-rl`` command's node (``plant`` stands for ``plant.<field>``)."""
    if command == "learner":
        return learner_parameters()
    if command == "plant":
        return plant_parameters()
    tree = ast.parse(_module_file(COMMANDS[command].module).read_text(encoding="utf-8"))
    return _declared_literals(tree) | _dict_keys(tree, "PARAMETERS", "PARAMETER_DOCS", "_NODE_OPTIONS")


def _check_file_argument(value: str, where: str) -> list[str]:
    """A repository path or a bare config name given to a command must exist."""
    if re.match(rf"(?:{'|'.join(REPO_FOLDERS)})/", value):
        return [] if (ROOT / value).exists() else [f"{where}: {value} does not exist"]
    if re.fullmatch(r"[\w-]+\.yaml", value):
        return [] if (ROOT / "config" / value).exists() else [f"{where}: config/{value} does not exist"]
    return []


def check_program_arguments(command: str, args: list[str], where: str) -> list[str]:
    """Problems with ``sutton-rl <command> args``: unknown options, parameters or files."""
    problems = []
    source = _module_file(COMMANDS[command].module).read_text(encoding="utf-8")
    own, ros = (args[: args.index("--ros-args")], args[args.index("--ros-args") + 1:]) if "--ros-args" in args \
        else (args, [])
    for token in own:
        if token.startswith("--"):
            option = token.split("=")[0]
            if f'"{option}"' not in source and f"'{option}'" not in source:
                problems.append(f"{where}: {command} has no option {option}")
        else:
            problems += _check_file_argument(token, where)
    params = program_parameters(command)
    for flag, value in zip(ros, ros[1:]):
        if flag != "-p":
            continue
        name, _, val = value.partition(":=")
        if name.split(".")[0] not in params:
            problems.append(f"{where}: {command} has no parameter {name}")
        problems += _check_file_argument(val, where)
    return problems


def launch_arguments() -> set[str]:
    return _dict_keys(ast.parse((ROOT / "launch" / "pair.launch.py").read_text(encoding="utf-8")), "ARGUMENTS")


def check_command(line: str) -> list[str]:
    """Problems with one README command line (empty: it names only things that exist)."""
    words = shlex.split(line, comments=True)
    where = f"README `{line}`"
    if words[0] == "make":
        problems = [f"{where}: no make target {t}" for t in words[1:] if "=" not in t and t not in make_targets()]
        for assignment in (w for w in words[1:] if w.startswith("ARGS=")):
            problems += check_program_arguments("demo", shlex.split(assignment[len("ARGS="):]), where)
        return problems
    if words[0] == "sutton-rl":
        rest = words[1:]
        while rest and rest[0] in CLI_OPTIONS:
            rest = rest[1:]
        if not rest:
            return []
        if rest[0] not in COMMANDS:
            return [f"{where}: sutton-rl has no command {rest[0]}"]
        return check_program_arguments(rest[0], rest[1:], where)
    if words[:3] == ["ros2", "run", "sutton_rl"] and len(words) > 3:
        if not (ROOT / "ros_exec" / words[3]).is_file() or words[3] not in COMMANDS:
            return [f"{where}: no ROS executable {words[3]} (ros_exec/)"]
        return check_program_arguments(words[3], words[4:], where)
    if words[:3] == ["ros2", "launch", "sutton_rl"] and len(words) > 3:
        if not (ROOT / "launch" / words[3]).is_file():
            return [f"{where}: no launch file launch/{words[3]}"]
        names = {w.partition(":=")[0] for w in words[4:] if ":=" in w}
        return [f"{where}: the launch files have no argument {n}" for n in sorted(names - launch_arguments())]
    if words[:3] == ["ros2", "lifecycle", "set"] and len(words) == 5:
        # ros2lifecycle's transitions (lifecycle_msgs/msg/Transition labels a managed learner serves)
        allowed = {"configure", "cleanup", "activate", "deactivate", "shutdown"}
        return [] if words[4] in allowed else [f"{where}: no lifecycle transition {words[4]}"]
    return [f"{where}: not a command this test knows (make, sutton-rl, ros2 run/launch sutton_rl, "
            "ros2 lifecycle set)"]


def test_readme_commands_name_real_targets_programs_options_and_files() -> None:
    commands = readme_commands()
    assert any(c.startswith("make demo") for c in commands) and any(c.startswith("make test") for c in commands)
    assert any(c.startswith("sutton-rl sweep") for c in commands), "README shows no sweep command"
    problems = [p for c in commands for p in check_command(c)]
    assert not problems, "\n".join(problems)


def test_readme_inline_parameters_are_declared() -> None:
    """An inline ``-p name:=value`` in the README is a parameter of some node program."""
    spans = re.findall(r"`-p ([\w.]+):=[^`]*`", _strip_code_blocks(README.read_text(encoding="utf-8")).replace("\n", " "))
    known = set().union(*(program_parameters(c) for c in ("learner", "plant", "record", "check-plant")))
    unknown = sorted(n for n in spans if n.split(".")[0] not in known)
    assert spans and not unknown, f"README names parameters no node declares: {unknown}"


@pytest.mark.parametrize("line, problem", [
    ("make demos", "no make target"),
    ('make demo ARGS="--taks acrobot"', "no option --taks"),
    ("sutton-rl swep config/sweep_small.yaml", "no command swep"),
    ("sutton-rl sweep config/sweep_smal.yaml", "does not exist"),
    ("sutton-rl sweep config/sweep_small.yaml --mdoe graph", "no option --mdoe"),
    ("sutton-rl plant --ros-args -p tsk:=acrobot", "no parameter tsk"),
    ("sutton-rl learner --ros-args -p config_file:=acrobt.yaml", "does not exist"),
    ("ros2 launch sutton_rl mountain_car.launch.py namespce:=p", "no argument namespce"),
    ("ros2 launch sutton_rl mountain.launch.py", "no launch file"),
    ("ros2 run sutton_rl lerner", "no ROS executable"),
    ("python3 -m sutton_rl", "not a command"),
])
def test_the_command_check_catches_a_wrong_command(line: str, problem: str) -> None:
    problems = check_command(line)
    assert any(problem in p for p in problems), f"{line!r}: expected a problem with {problem!r}, got {problems}"


def test_the_command_check_passes_real_commands() -> None:
    for line in ("make test-fast", "sutton-rl --help", "sutton-rl plant --ros-args -p plant.gravity:=0.0025",
                 "ros2 run sutton_rl check_plant --ros-args -r __ns:=/x",
                 "sutton-rl analyze runs/demo/mcap --out figs --first 20 --log-y"):
        assert check_command(line) == [], line
