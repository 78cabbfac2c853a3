"""Every refusal is one line (issue 10, part 6): the learner and plant programs, in-process.

A start-up value that a parameter's descriptor refuses (rclpy raises at declare time), a
value the config refuses, a malformed ROS argument, a YAML syntax error, a file that is no
experiment, a tiling too big for memory: exit status 2 and one line on stderr naming the
field, the value and what is allowed; never a traceback, never a file's contents.
"""

from __future__ import annotations

import pytest

pytestmark = pytest.mark.requires_ros
pytest.importorskip("rclpy")

SECRET = "root:x:0:0:do-not-print-me"

LEARNER_CASES = [
    (["-p", "lambda:=2.0"], "lambda = 2.0 is invalid: a number in [0, 1]"),
    (["-p", "alpha:=-1.0"], "alpha = -1.0 is invalid: a number in (0, 100]"),
    (["-p", "alpha:=nan"], "alpha = nan is invalid: a number in (0, 100]"),  # 0 is refused too: its real range
    (["-p", "gamma:=nan"], "gamma = nan is invalid: a number in (0, 1]"),
    (["-p", "plant_timeout:=-1.0"], "plant_timeout = -1.0 is invalid: a number in (0, 3600]"),
    (["-p", "alpha:=1"], "alpha = 1 is invalid: a number in (0, 100] (write 1.0"),
    (["-p", "alpha:=abc"], "alpha = 'abc' is invalid: a number"),
    (["-p", "alpha:=0.0"], "agent.alpha = 0.0 is invalid"),
    (["-p", "seed:=-5"], "seed = -5 is invalid: an integer in [0, "),
    (["-p", "trials:=-1"], "trials = -1 is invalid: an integer in [0, "),
    (["-p", "reward_limit:=0.0"], "reward_limit = 0.0 is invalid: a finite number > 0"),
    (["-p", "trace:=dutch"], "agent.trace = 'dutch' is invalid: one of"),
    (["-p", "low:=[-1.2]"], "tiles.low = [-1.2] is invalid"),
    (["-p", "tilings:=[{dims:[0,1]}]"], "invalid ROS arguments: "),
    (["-p", 'tilings:="[{dims: [0, 1], intervals: 3000, count: 1000}]"'], "GiB; this machine has"),
]
PLANT_CASES = [
    (["-p", "seed:=-5"], "seed = -5 is invalid: an integer in [0, "),
    (["-p", "max_steps:=-1"], "max_steps = -1 is invalid: an integer in [0, "),
    (["-p", "rate_hz:=nan"], "rate_hz = nan is invalid: a number in [0.01, 1000]"),
    (["-p", "seed:=abc"], "seed = 'abc' is invalid: an integer"),
    (["-p", "safe_action:=7"], "safe_action = 7 is invalid: an integer in [-1, 2]"),
    (["-p", "clock_dt:=-0.1"], "clock_dt = -0.1 is invalid: a number in [0, 3600]"),
    (["-p", "mode:=realtime", "-p", "clock_dt:=0.1"], "clock_dt = 0.1 is not allowed in real-time mode"),
    (["-p", "task:=cartpole_x"], "task = 'cartpole_x' is not allowed"),
    (["-p", "mode:=[1,2"], "invalid ROS arguments: "),
]


def _one_line(capfd, rc: int, prog: str, want: str) -> str:
    err = capfd.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert rc == 2, err
    assert len(lines) == 1, err  # one line: no traceback, no log lines
    assert lines[0].startswith(f"{prog}: ") and want in lines[0], lines[0]
    assert "Traceback" not in err and SECRET not in err
    return lines[0]


@pytest.mark.parametrize(("args", "want"), LEARNER_CASES, ids=[" ".join(a) for a, _ in LEARNER_CASES])
def test_a_bad_learner_parameter_is_one_line_and_exit_2(capfd, args, want):
    from sutton_rl.ros.learner import PROG, main

    _one_line(capfd, main(["--ros-args", "-p", "autostart:=false", *args]), PROG, want)


@pytest.mark.parametrize(("args", "want"), PLANT_CASES, ids=[" ".join(a) for a, _ in PLANT_CASES])
def test_a_bad_plant_parameter_is_one_line_and_exit_2(capfd, args, want):
    from sutton_rl.ros.plant import PROG, main

    _one_line(capfd, main(["--ros-args", *args]), PROG, want)


@pytest.mark.parametrize("program", ["learner", "plant"])
def test_bad_config_files_are_one_line_naming_the_file_never_its_contents(capfd, tmp_path, program):
    from sutton_rl.ros import learner, plant

    mod = learner if program == "learner" else plant
    syntax = tmp_path / "syntax.yaml"
    syntax.write_text(f"task: {{name: mountain_car\n# {SECRET}\nagent: [1, 2\n")
    text = tmp_path / "passwd"
    text.write_text(f"{SECRET}\ndaemon:x:1:1\n")
    binary = tmp_path / "bin.yaml"
    binary.write_bytes(b"\xff\xfe\x00" + SECRET.encode())
    for path, want in ((syntax, f"{syntax}:3:1: YAML syntax error"), (text, f"{text}: experiment must be a mapping"),
                       (binary, f"{binary}: not a UTF-8 text file"), (tmp_path / "none.yaml", "none.yaml' not found")):
        line = _one_line(capfd, mod.main(["--ros-args", "-p", f"config_file:={path}"]), mod.PROG, want)
        assert SECRET not in line


OTHER_CASES = [
    ("sutton_rl.ros.plant_host", "plant_host_main", "sutton-rl plant_host", ["-p", "seed:=-3"],
     "seed = -3 is invalid: an integer in [0, "),
    ("sutton_rl.ros.plant_host", "plant_host_main", "sutton-rl plant_host", ["-p", "seed:=[{a:1}]"],
     "invalid ROS arguments: "),
    ("sutton_rl.ros.recorder", "main", "sutton-rl record", ["-p", "flush_period:=-1.0"],
     "flush_period = -1.0 is invalid: a number in [0.05, 3600]"),
    ("sutton_rl.ros.recorder", "main", "sutton-rl record", ["-p", "budget_bytes:=x"],
     "budget_bytes = 'x' is invalid: an integer"),
    ("sutton_rl.ros.check_plant", "main", "sutton-rl check-plant", ["-p", "timeout:=abc"],
     "timeout = 'abc' is invalid: a number in [0.001, 3600]"),
    ("sutton_rl.ros.gym_plant", "main", "sutton-rl plant", ["-p", "gymnasium_id:=3"],
     "gymnasium_id = 3 is invalid: a string"),
    ("sutton_rl.ros.experiment_manager", "node_main", "sutton-rl experiment_manager", ["-p", "sweep:=3"],
     "sweep = 3 is invalid: a string"),
    ("sutton_rl.ros.experiment_manager", "node_main", "sutton-rl experiment_manager", ["-p", "sweep:=[{a:1}]"],
     "invalid ROS arguments: "),
]


@pytest.mark.parametrize(("module", "func", "prog", "args", "want"), OTHER_CASES,
                         ids=[f"{c[2].split()[-1]} {' '.join(c[3])}" for c in OTHER_CASES])
def test_the_other_programs_refuse_a_bad_parameter_in_one_line(capfd, module, func, prog, args, want):
    import importlib

    main = getattr(importlib.import_module(module), func)
    _one_line(capfd, main(["--ros-args", *args]), prog, want)


def test_a_parameter_the_node_does_not_have_is_named_with_a_close_match():
    """rclpy ignores an undeclared override silently: a misspelt name would run the default."""
    import rclpy
    from rclpy.node import Node

    from sutton_rl.ros.params import unknown_overrides, warn_unknown

    ctx = rclpy.Context()
    rclpy.init(args=["x", "--ros-args", "-p", "tsk:=puddle_world", "-p", "sed:=3", "-p", "zzz:=1"], context=ctx)
    try:
        node = Node("refusal_probe", context=ctx)
        node.declare_parameter("task", "mountain_car")
        node.declare_parameter("seed", 0)
        assert unknown_overrides(node) == ["sed", "tsk", "zzz"]
        said: list[str] = []
        node.get_logger().warning = said.append  # the one line, read back
        assert warn_unknown(node) == ["sed", "tsk", "zzz"]
        assert len(said) == 1 and "sed (did you mean seed?), tsk (did you mean task?), zzz;" in said[0], said
        node.declare_parameter("tsk", "")
        node.declare_parameter("sed", 0)
        node.declare_parameter("zzz", 0)
        assert unknown_overrides(node) == []
        node.destroy_node()
    finally:
        ctx.try_shutdown()


PROGRAMS = [
    ("sutton_rl.ros.learner", "main", "sutton-rl learner"),
    ("sutton_rl.ros.plant", "main", "sutton-rl plant"),
    ("sutton_rl.ros.gym_plant", "main", "sutton-rl plant"),
    ("sutton_rl.ros.plant_host", "plant_host_main", "sutton-rl plant_host"),
    ("sutton_rl.ros.recorder", "main", "sutton-rl record"),
    ("sutton_rl.ros.check_plant", "main", "sutton-rl check-plant"),
    ("sutton_rl.ros.experiment_manager", "node_main", "sutton-rl experiment_manager"),
]


@pytest.mark.parametrize(("module", "func", "prog"), PROGRAMS, ids=[f"{m.split('.')[-1]}.{f}" for m, f, _ in PROGRAMS])
def test_every_program_reads_its_command_line_alike(capfd, module, func, prog):
    """--help: usage on stdout, 0; a stray argument: one line, 2; a malformed ROS argument: one line, 2."""
    import importlib

    main = getattr(importlib.import_module(module), func)
    assert main(["--help"]) == 0
    out = capfd.readouterr()
    assert out.out.strip() and not out.err.strip(), out
    line = _one_line(capfd, main(["stray.yaml"]), prog, "unexpected arguments ['stray.yaml']")
    assert "--ros-args" in line
    _one_line(capfd, main(["--ros-args", "-p", "x:=[{a:1}]"]), prog, "invalid ROS arguments: ")


def test_a_mapping_for_gymnasium_kwargs_is_told_how_to_quote_it(capfd):
    from sutton_rl.ros.gym_plant import PROG, main

    line = _one_line(capfd, main(["--ros-args", "-p", "gymnasium_id:=CartPole-v1", "-p",
                                  "gymnasium_kwargs:={max_episode_steps: 5}"]), PROG, "invalid ROS arguments: ")
    assert "give the mapping as a YAML string" in line and "quote a YAML value" not in line, line  # one hint


def test_an_unknown_ros_argument_is_told_where_program_options_go(capfd):
    from sutton_rl.ros.plant import PROG, main

    line = _one_line(capfd, main(["--ros-args", "--help"]), PROG, "unknown ROS arguments ['--help']")
    assert "go before it" in line and "quote" not in line, line


@pytest.mark.parametrize("passes_on", [False, True])
def test_run_node_names_a_parameter_the_node_does_not_have(passes_on):
    """run_node warns (once, with the close match) unless the node passes its parameters on (the plant host)."""
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node

    from sutton_rl.ros.main import run_node

    said: list[str] = []

    def make(ctx):
        node = Node("refusal_probe_node", context=ctx)
        node.declare_parameter("seed", 0)
        node.passes_parameters_on = passes_on
        node.get_logger().warning = said.append
        return node

    rc = run_node("probe", ["--ros-args", "-p", "sed:=3"], make, SingleThreadedExecutor, done=lambda _: True)
    assert rc == 0
    if passes_on:
        assert said == []
    else:
        assert len(said) == 1 and "sed (did you mean seed?)" in said[0], said


HELP_PROGRAMS = ["learner", "plant", "record", "check-plant", "plant_host", "experiment_manager"]
_HELP_END = "--- end of --help, exit status:"
# Each program's ``sutton_rl.apps.cli PROGRAM --help`` run as ``python -m`` runs it (runpy), one after the
# other in one interpreter: six start-ups of rclpy & co cost seconds; -OO holds for the whole process.
_EVERY_HELP = f"""
import runpy, sys, traceback
for program in sys.argv[1:]:
    sys.argv = ["sutton_rl.apps.cli", program, "--help"]
    try:
        runpy.run_module("sutton_rl.apps.cli", run_name="__main__", alter_sys=True)
        status = "no SystemExit"
    except SystemExit as exc:
        status = 0 if exc.code is None else exc.code
    except BaseException:
        traceback.print_exc(file=sys.stdout)
        status = "an exception"
    sys.stderr.flush()
    print("\\n{_HELP_END}", status, flush=True)
"""


@pytest.fixture(scope="module")
def help_under_OO() -> dict[str, tuple[str, str]]:
    """Each program's ``--help`` under ``python -OO``: program -> (exit status, what it printed)."""
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-OO", "-c", _EVERY_HELP, *HELP_PROGRAMS],
                         capture_output=True, text=True, timeout=240)
    assert out.returncode == 0, out.stderr[-2000:]
    # help 1, END status 1, help 2, END status 2, ...
    parts = out.stdout.split(f"\n{_HELP_END} ")
    assert len(parts) == len(HELP_PROGRAMS) + 1, (out.stdout[-2000:], out.stderr[-2000:])
    texts = [parts[0]] + [p.partition("\n")[2] for p in parts[1:-1]]
    statuses = [p.partition("\n")[0] for p in parts[1:]]
    return {p: (c, t) for p, c, t in zip(HELP_PROGRAMS, statuses, texts)}


@pytest.mark.parametrize("program", HELP_PROGRAMS)
def test_help_survives_python_OO(program, help_under_OO):
    """--help does not lean on docstrings (gone under -OO): a usage line and what the program is."""
    status, text = help_under_OO[program]
    assert status == "0", text[-2000:]
    lines = [line for line in text.splitlines() if line.strip()]
    assert lines[0].startswith("usage: ") and len(lines) >= 2, text


def test_the_recorders_help_names_every_parameter_it_declares(capfd):
    import re
    from pathlib import Path

    from sutton_rl.ros import recorder

    declared = re.findall(r'declare\(self, "(\w+)"', Path(recorder.__file__).read_text())
    assert recorder.main(["--help"]) == 0
    out = capfd.readouterr().out
    assert len(declared) >= 7 and all(f"-p {name}:=" in out for name in declared), (declared, out)
