"""The experiment manager: run a λ–α sweep, as a command or as a ROS 2 node.

Usage::

    sutton-rl sweep config/sweep_figure6_mountain_car.yaml [--out DIR] [--threads N]
                    [--resume | --fresh] [--record | --no-record] [--mode fast|graph]
                    [--ray [ADDRESS] | --submit http://HEAD:8265] [--pairs N | --namespaces /a,/b | --discover]
                    [--trial-timeout S]
                    [--plan] [--quiet] [--no-figures] [--ros-args ...]

    ros2 run sutton_rl experiment_manager --ros-args -p sweep:=sweep_small.yaml
                    [-p mode:=graph -p pairs:=2] [-p ray:=auto] [-p out:=DIR] [-p fresh:=true] [-p record:=false] ...

The node (``experiment_manager``, :func:`node_main`) takes the sweep file as its ``sweep``
parameter and the command's options as parameters of the same names (:data:`PARAMETER_DOCS`,
``ros2 run sutton_rl experiment_manager --help``); it runs the sweep once, publishes its
progress on ``~/progress`` (JSON) and exits with the command's status.  A sweep file is
found like a learner's ``config_file``: an absolute path, a path from the working directory,
or a name in the installed ``share/sutton_rl/config``.

The sweep runs every cell's runs not yet in ``DIR/journal.jsonl`` (default
``runs/<sweep name>/``), so killing it and running the same command again continues where it
stopped.  Every trial is recorded (unless the sweep file says ``record: false`` or
``--no-record`` is given) into ``DIR/recordings/``, one MCAP file per cell (docs/RECORDING.md).
At the end it prints the best α per λ per task and trace kind, writes ``results.csv``,
``best_alpha.csv`` and ``results.json`` into ``DIR`` and draws Figures 6 and 7 into
``DIR/figures/`` with :mod:`sutton_rl.results.plots`.

The execution backend is chosen by ``--mode`` from :data:`BACKENDS`:

* ``fast`` — the batched in-process runner; with ``--ray`` each batch is a Ray task running
  the same runner (:class:`sutton_rl.sweep.ray_backend.RayBackend`): ``--ray`` alone on a
  Ray instance started on this machine, ``--ray auto`` / ``--ray HOST:PORT`` on a Ray
  cluster this machine belongs to, and ``--submit http://HEAD:8265 --out /ABS/PATH`` from
  anywhere else: the same command submitted as a Ray job that runs on the head
  (:mod:`sutton_rl.sweep.ray_jobs`; docs/SWEEPS.md, "Sweeps on a cluster"); recording
  included.  This command imports Ray only then, and rclpy only in graph mode;
* ``graph`` — learner/plant node pairs over ROS topics
  (:class:`sutton_rl.ros.graph_backend.GraphBackend`): ``--pairs N`` starts N local pairs
  (namespaces ``/w0`` … ``/w{N-1}``, their logs in ``DIR/graph_logs/``), ``--namespaces
  /a,/b`` uses pairs already running (e.g. on other machines with the same
  ``ROS_DOMAIN_ID``; plants started with ``sutton-rl plant_host``), and
  ``--discover`` finds the pairs in the domain.

Both give the same results for the same seeds.  Arguments after ``--ros-args`` go to the
manager's ROS context (e.g. ``-r __ns:=...`` is not needed; ``--log-level``).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

from sutton_rl.core.config import ConfigError
from sutton_rl.experiment import resolve_config
from sutton_rl.files import WriteFailed
from sutton_rl.folder_lock import FolderBusy, FolderLock
from sutton_rl.mcap.recording import RecordingError
from sutton_rl.results.model import CellResult, best_alphas, format_best_table, summarise, write_results
from sutton_rl.sweep import ray_jobs  # Ray's own modules: only inside its functions
from sutton_rl.sweep.execute import Backend, Progress, SweepRun, execute
from sutton_rl.sweep.fast import FastBackend
from sutton_rl.sweep.folder import OWN_FILES, RECORDINGS, STALE, FolderError, SweepFolder
from sutton_rl.sweep.journal import LOCK_PROGRAM, Journal
from sutton_rl.sweep.plan import plan
from sutton_rl.sweep.size import OVERRIDE, refusal, sweep_size
from sutton_rl.sweep.spec import ERROR_MEASURES, SweepConfig, SweepError, load_sweep

PROG = "sutton-rl sweep"
#: Exit statuses (``sutton-rl sweep --help`` lists them).
EXIT_OK = 0
EXIT_FAILED = 1  # the sweep stopped: a journal that does not check out, a run that kept aborting, a backend error
EXIT_USAGE = 2  # refused before anything ran: a bad file or option, too large, a busy folder, a file in the way
EXIT_WRITE = 3  # an output could not be written (a full disk...): one line names path, free bytes and what
#: --plan lists the cells themselves up to this many (the counts always).
PLAN_LIST_MAX = 1000


class ModeUnavailable(RuntimeError):
    """The chosen execution mode cannot run in this version."""


def _names(text: str | None) -> tuple[str, ...]:
    return tuple(n.strip() for n in (text or "").split(",") if n.strip())


def _fast(args: argparse.Namespace, sweep: SweepConfig, recordings: Path | None) -> Backend:
    if args.pairs is not None or args.namespaces or args.discover or args.clock_dt:
        raise ModeUnavailable("--pairs, --namespaces, --discover and --clock-dt are options of --mode graph")
    if args.ray is None:
        return FastBackend(threads=args.threads, recordings=recordings, snapshot_every=sweep.snapshot_every)
    from sutton_rl.sweep.ray_backend import RayBackend, RayConfig, RayUnavailable

    try:
        cfg = RayConfig(address=args.ray, cpus=args.threads)
    except ValueError as exc:
        raise ModeUnavailable(str(exc)) from None
    try:
        return RayBackend(cfg, recordings=recordings, snapshot_every=sweep.snapshot_every)
    except RayUnavailable as exc:
        raise ModeUnavailable(str(exc)) from None


def _graph(args: argparse.Namespace, sweep: SweepConfig, recordings: Path | None) -> Backend:
    if args.ray is not None:
        raise ModeUnavailable("--ray is an option of --mode fast (graph mode runs plant/learner pairs: --pairs, "
                              "--namespaces or --discover)")
    errors = [t for t in sweep.tasks if t.measure in ERROR_MEASURES]
    if errors:  # the nodes publish no value errors (the topic contract has no field for them)
        raise ModeUnavailable(f"task {errors[0].label}: measure {errors[0].measure} needs --mode fast (the in-process "
                              "runner computes the value errors after each trial; the learner node does not publish "
                              "them)")
    if not (args.pairs or args.namespaces or args.discover):
        raise ModeUnavailable("graph mode needs its worker pairs: --pairs N (start N local plant/learner pairs), "
                              "--namespaces /a,/b (pairs already running) or --discover (the pairs in the ROS domain)")
    try:
        from sutton_rl.ros.graph_backend import GraphBackend, GraphConfig
    except ModuleNotFoundError as exc:
        raise ModeUnavailable(f"graph mode needs ROS 2 (Python module {exc.name} is not installed); "
                              "use --mode fast (the in-process runner, same results for the same seeds)") from None
    try:
        cfg = GraphConfig(spawn=args.pairs or 0, namespaces=_names(args.namespaces),
                          trial_timeout=args.trial_timeout, log_dir=str(args.out_path / "graph_logs"),
                          ros_args=args.ros_args, clock_dt=args.clock_dt)
    except ValueError as exc:
        raise ModeUnavailable(str(exc)) from None
    return GraphBackend(cfg, recordings=recordings, snapshot_every=sweep.snapshot_every)


#: ``--mode`` -> backend factory.  A graph backend implements :class:`sutton_rl.sweep.execute.Backend`.
#: A factory gets the parsed arguments, the sweep and the recording directory (None: no recording).
BACKENDS: dict[str, Callable[[argparse.Namespace, SweepConfig, Path | None], Backend]] = {
    "fast": _fast, "graph": _graph}


HELP_EPILOG = """\
the output folder (--out, default runs/<sweep name>):
  journal.jsonl  every completed run, one line each, appended and fsync'ed; each line carries
                 a checksum of its content (a line changed by hand or damaged is refused,
                 naming its line). The same command resumes from it (--resume, the default):
                 nothing completed is run again, the results equal an uninterrupted sweep's.
  manifest.json  the files this sweep wrote and the cells of its plan.
  sutton_rl.lock held (flock) by the running sweep: a second sweep on the folder is refused,
                 naming the holder's PID and host. Readers (sutton-rl analyze) take no lock.
  results.csv, best_alpha.csv, results.json, sweep.yaml, figures/, recordings/ (one MCAP
                 per cell); recordings of cells no longer in the plan are moved to stale/.
--fresh removes only the files manifest.json lists (what this sweep wrote), nothing else;
  a file that is not the sweep's where it would write an output is refused, not overwritten.
  A folder of an older version (journal format 1) is adopted: its files of the project's
  own names count as the sweep's; the journal is upgraded to format 2.
a sweep larger than %(cells)s cells, %(runs)s runs, the free memory or (recording) the
  free disk is refused before it starts; --plan prints the sizes; %(override)s lifts it.
exit status: 0 done; 1 the sweep stopped (a journal that does not check out, a run that
  kept aborting, a backend error); 2 refused before anything ran (a bad file or option,
  too large, a busy folder, a file in the way); 3 an output could not be written (e.g. a
  full disk; one line names the path, the free bytes and what; resume after freeing space).
"""


def _positive_int(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if n < 1:
        raise argparse.ArgumentTypeError(f"{n} must be >= 1")
    return n


def build_parser() -> argparse.ArgumentParser:
    """The command line of ``sutton-rl sweep``."""
    from sutton_rl.sweep.size import MAX_CELLS, MAX_RUNS

    p = argparse.ArgumentParser(prog=PROG, description="Run a lambda-alpha sweep (resumable).",
                                formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog=HELP_EPILOG % {"cells": f"{MAX_CELLS:,}", "runs": f"{MAX_RUNS:,}",
                                                      "override": OVERRIDE})
    p.add_argument("file", nargs="?", help="sweep file, e.g. config/sweep_figure6_mountain_car.yaml")
    p.add_argument("--out", help="output directory (default: runs/<sweep name>)")
    p.add_argument("--threads", type=_positive_int, default=None, help="cores to use (default: all)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--resume", dest="fresh", action="store_false", default=False,
                   help="continue from the journal in the output directory (default)")
    g.add_argument("--fresh", dest="fresh", action="store_true",
                   help="first remove the files this sweep wrote into the output directory (those its "
                        "manifest.json lists: journal, results, recordings, figures); other files stay")
    p.add_argument("--mode", choices=sorted(BACKENDS), default="fast", help="execution backend (default: fast)")
    pg = p.add_mutually_exclusive_group()
    pg.add_argument("--pairs", type=_positive_int, default=None,
                    help="graph mode: start N local plant/learner pairs (namespaces /w0, /w1, ...)")
    pg.add_argument("--namespaces", default=None,
                    help="graph mode: comma-separated namespaces of running pairs, e.g. /hostA/p0,/hostB/p0")
    pg.add_argument("--discover", action="store_true",
                    help="graph mode: use the pairs found in the ROS domain (learners serving start_run)")
    p.add_argument("--clock-dt", type=float, default=0.0, metavar="S",
                   help="graph mode with --pairs: each pair runs in simulated time, S seconds a step on its own "
                        "<ns>/clock (default 0: wall time)")
    p.add_argument("--ray", nargs="?", const="local", default=None, metavar="ADDRESS",
                   help="fast mode on Ray (pip install \"sutton_rl[ray]\"): no ADDRESS or 'local' starts a Ray "
                        "instance here (--threads: its CPUs); 'auto' or HOST:PORT uses a running cluster this "
                        "machine belongs to")
    p.add_argument("--submit", default=None, metavar="URL",
                   help="submit the sweep as a Ray job to the head's job server, e.g. http://10.0.0.1:8265, and "
                        "follow its logs (it runs there with --ray auto); needs --out /ABS/PATH on the head")
    p.add_argument("--submitted-by", default=None, help=argparse.SUPPRESS)  # the submitter's versions (ray_jobs)
    p.add_argument("--trial-timeout", type=float, default=30.0,
                   help="graph mode: seconds without a trial summary (plus max_steps/200) before a pair is given up")
    r = p.add_mutually_exclusive_group()
    r.add_argument("--record", dest="record", action="store_true", default=None,
                   help="record every trial as MCAP in DIR/recordings (default: the sweep file's record, true)")
    r.add_argument("--no-record", dest="record", action="store_false", help="do not record")
    p.add_argument("--plan", action="store_true",
                   help="print the cells, runs, an upper bound of agent-steps, memory and MCAP bytes; run nothing")
    p.add_argument(OVERRIDE, dest="allow_large", action="store_true",
                   help="run a sweep larger than the cell or run limit, the free memory or disk")
    p.add_argument("--quiet", action="store_true", help="no progress line")
    p.add_argument("--no-figures", dest="figures", action="store_false", help="do not draw the figures")
    return p


def _strip_ros_args(argv: list[str]) -> list[str]:
    # `ros2 run sutton_rl experiment_manager ...` appends --ros-args; they are for nodes.
    return argv[: argv.index("--ros-args")] if "--ros-args" in argv else argv


def _ros_args(argv: list[str]) -> tuple[str, ...]:
    # What follows --ros-args: handed to the ROS context of a graph / remote backend, less
    # parameter settings (-p, --param, --params-file), which are the manager's own.
    rest = list(argv[argv.index("--ros-args") + 1:]) if "--ros-args" in argv else []
    out: list[str] = []
    i = 0
    while i < len(rest):
        if rest[i] in ("-p", "--param", "--params-file") and i + 1 < len(rest):
            i += 2
            continue
        if rest[i] != "--ros-args":
            out.append(rest[i])
        i += 1
    return tuple(out)


def _figures(folder: SweepFolder, sweep: SweepConfig, results: Sequence[CellResult]) -> str:
    """Draw Figures 6 and 7 from the results with :mod:`sutton_rl.results.plots`; say what was drawn.

    The sweep's own numbers are handed over (the figures otherwise come from MCAP recordings),
    so the figures show exactly the table printed here, best α included (one rule:
    :func:`~sutton_rl.results.model.best_alphas`).  A file in ``figures/`` that the sweep did
    not write and that a figure would replace keeps the figures from being drawn.
    """
    try:
        from sutton_rl.results import plots
        from sutton_rl.results.curves import sweep_row
    except ModuleNotFoundError as exc:
        return f"figures: not drawn ({exc.name} is not installed)"
    out = folder.out
    fig_dir = out / "figures"
    tasks = {t.label for t in sweep.tasks}
    names = {"best_alpha.png", "best_alpha.svg", "best_alpha.csv"} | {
        f"sweep_{t}.{ext}" for t in tasks for ext in ("png", "svg", "csv")}
    foreign = sorted(n for n in names if (fig_dir / n).exists() and not folder.owns(f"figures/{n}"))
    if foreign:
        return (f"figures: not drawn: {fig_dir / foreign[0]} is not a file this sweep wrote; move it away and run "
                "the same command again to draw them")
    cap = {t.label: t.max_steps for t in sweep.tasks}
    table = [sweep_row(r, max_steps=cap[r.task], incomplete_runs=sweep.runs - r.runs) for r in results if r.runs]
    fig_dir.mkdir(parents=True, exist_ok=True)
    folder.claim(f"figures/{n}" for n in names)
    written = plots.plot_sweep(table, fig_dir)
    written += plots.plot_best_alpha(best_alphas(results), fig_dir, table)
    folder.claim(f"figures/{Path(p).name}" for p in written)
    return f"figures: {len(written)} files in {fig_dir}"


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``sutton-rl sweep`` / ``sutton-rl experiment_manager``; returns the exit status."""
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    args = parser.parse_args(_strip_ros_args(argv))
    args.ros_args = _ros_args(argv)
    if args.file is None and args.ray not in (None, "local", "auto") and args.ray.endswith((".yaml", ".yml")):
        args.file, args.ray = args.ray, "local"  # `sweep --ray FILE`: the optional address took the file
    if args.file is None:
        parser.error("give a sweep file: sutton-rl sweep FILE (as a ROS node: ros2 run sutton_rl "
                     "experiment_manager --ros-args -p sweep:=FILE)")
    if args.ray is not None:  # before anything: ray:// (Ray Client, retired) is refused pointing to --submit
        from sutton_rl.sweep.ray_backend import check_address

        try:
            check_address(args.ray)
        except ValueError as exc:
            print(f"{PROG}: {exc}", file=sys.stderr)
            return EXIT_USAGE
    try:
        sweep = load_sweep(resolve_config(args.file))
    except ConfigError as exc:
        print(f"{PROG}: {args.file}: {exc}", file=sys.stderr)
        return EXIT_USAGE
    refused = None if args.submitted_by is None else ray_jobs.other_submitter(args.submitted_by)
    if refused:
        print(f"{PROG}: {refused}", file=sys.stderr)
        return EXIT_USAGE
    if args.submit is not None and not args.plan:
        return _submit(args, sweep)
    from sutton_rl.processes import Stopped, StopSignals

    try:
        with StopSignals():  # SIGTERM (ray job stop, kill) and SIGHUP end the sweep as Ctrl-C does: in order
            return run_sweep(args, sweep)
    except Stopped as exc:
        print(f"{PROG}: stopped by {exc.name}: every completed batch is in the journal; the same command resumes "
              "from there", file=sys.stderr)
        return exc.exit_status


def _submit(args: argparse.Namespace, sweep: SweepConfig) -> int:
    """``--submit URL``: the sweep as a Ray job on the head (:mod:`sutton_rl.sweep.ray_jobs`); its exit status."""
    clash = [opt for opt, given in (("--ray", args.ray is not None), ("--mode graph", args.mode != "fast"),
                                    ("--threads", args.threads is not None), ("--pairs", args.pairs is not None),
                                    ("--namespaces", bool(args.namespaces)), ("--discover", args.discover),
                                    ("--clock-dt", bool(args.clock_dt)))
             if given]
    try:
        if clash:
            raise ValueError(f"{clash[0]} is not an option of --submit (the job runs fast mode on the whole cluster, "
                             "--ray auto, with each node's CPUs)")
        ray_jobs.check_submit(args.submit, args.out)
    except ValueError as exc:
        print(f"{PROG}: {exc}", file=sys.stderr)
        return EXIT_USAGE
    options = (["--fresh"] if args.fresh else []) + (["--quiet"] if args.quiet else []) \
        + ({True: ["--record"], False: ["--no-record"]}.get(args.record, [])) \
        + ([] if args.figures else ["--no-figures"]) + ([OVERRIDE] if args.allow_large else [])
    try:
        return ray_jobs.submit(args.submit, sweep.source or args.file, args.out, options)
    except SweepError as exc:
        print(f"{PROG}: {exc}", file=sys.stderr)
        return EXIT_USAGE


def run_sweep(args: argparse.Namespace, sweep: SweepConfig,
              on_batch: Callable[[SweepRun, Progress | None], None] | None = None) -> int:
    """Run ``sweep`` with the options ``args`` (those of :func:`build_parser`); the exit status.

    ``on_batch(done_so_far, progress)`` is called after every batch (the node serves its
    services and publishes its progress there).
    """
    out = Path(args.out) if args.out else Path("runs") / sweep.name
    record = sweep.record if args.record is None else args.record
    size = sweep_size(sweep, record)
    too_large = None if getattr(args, "allow_large", False) else refusal(size, out)
    if args.plan:
        return _print_plan(sweep, size, too_large)
    if too_large:
        print(f"{PROG}: {too_large}", file=sys.stderr)
        return EXIT_USAGE
    cells = plan(sweep)
    recordings = out / RECORDINGS if record else None
    args.out_path = out
    new_folder = not out.exists()
    try:
        lock = FolderLock(out, LOCK_PROGRAM)
    except FolderBusy as exc:
        print(f"{PROG}: {exc}", file=sys.stderr)
        return EXIT_USAGE
    with lock:
        try:
            status = _run_locked(args, sweep, cells, out, record, recordings, lock, on_batch)
            if status == EXIT_USAGE and new_folder:  # refused before anything ran: leave no folder behind
                _remove_new_folder(lock, out)
            return status
        except (WriteFailed, RecordingError) as exc:  # a full disk, a quota: one line, the journal keeps what completed
            print(f"{PROG}: {exc}", file=sys.stderr)
            return EXIT_WRITE
        except SweepError as exc:
            print(f"{PROG}: {exc}", file=sys.stderr)
            if new_folder:  # e.g. a Ray cluster refused before anything ran: an empty folder is not left behind
                _remove_new_folder(lock, out)
            return EXIT_FAILED
        except OSError as exc:  # e.g. a recording that could not be written
            from sutton_rl.files import describe_failure

            where = getattr(exc, "filename", None) or out
            print(f"{PROG}: {describe_failure(where, 'the sweep output', exc)}", file=sys.stderr)
            return EXIT_WRITE


def _remove_new_folder(lock: FolderLock, out: Path) -> None:
    """Remove the folder this run made, if only its lock file is in it (nothing ran)."""
    with contextlib.suppress(OSError):
        if [p.name for p in out.iterdir()] == [lock.path.name]:
            lock.path.unlink()
            out.rmdir()


def _print_plan(sweep: SweepConfig, size: Any, too_large: str | None) -> int:
    """``--plan``: the counts and bounds (the cells themselves when there are few), without building a large plan."""
    from sutton_rl.sweep.size import MAX_RUNS

    if size.cells <= PLAN_LIST_MAX and size.runs <= MAX_RUNS:  # plan() draws every run's seed
        for c in plan(sweep):
            print(c.key)
    print(f"{size.cells} cells x {sweep.runs} runs = {size.runs} runs")
    print(f"plan: {size.describe()}")
    if too_large:
        print(f"{PROG}: {too_large}", file=sys.stderr)
        return EXIT_USAGE
    return EXIT_OK


def _run_locked(args: argparse.Namespace, sweep: SweepConfig, cells: list, out: Path, record: bool,
                recordings: Path | None, lock: FolderLock,
                on_batch: Callable[[SweepRun, Progress | None], None] | None) -> int:
    """The sweep, once the folder's lock is held: folder checks, journal, execution, results."""
    try:
        folder = SweepFolder(out, sweep.name)
    except FolderError as exc:
        print(f"{PROG}: {exc}", file=sys.stderr)
        return EXIT_USAGE
    keys = [c.key for c in cells]
    try:
        backend = BACKENDS[args.mode](args, sweep, recordings)
    except ModeUnavailable as exc:
        print(f"{PROG}: {exc}", file=sys.stderr)
        return EXIT_USAGE
    with contextlib.closing(backend):
        if folder.adopted:  # said before --fresh acts on what it adopted
            print(f"adopted {out}: written before the manifest (journal format 1); the files of the project's own "
                  "names that its journal accounts for are this sweep's, listed in manifest.json")
        if args.fresh:
            removed, kept = folder.fresh()
            print(f"--fresh: removed {removed} files this sweep wrote in {out}"
                  + (f"; kept {len(kept)} other files ({', '.join(kept[:5])}{', ...' if len(kept) > 5 else ''})"
                     if kept else ""))
        try:
            folder.check_outputs(keys, record)
        except FolderError as exc:
            print(f"{PROG}: {exc}", file=sys.stderr)
            return EXIT_USAGE
        folder.claim(OWN_FILES)
        with Journal(out, sweep.name, recording=record, lock=lock) as journal:
            if journal.upgraded:
                print(f"{out / journal.path.name}: journal upgraded to format 2 (a checksum on every line)")
            folder.set_cells(keys)
            moved = folder.tidy_recordings(keys, {o.cell for o in journal.records})
            if moved:
                print(f"moved {len(moved)} recordings of cells not in this sweep's plan to {out / STALE}: "
                      + ", ".join(moved))
            if folder.restored:
                print(f"moved {len(folder.restored)} recordings of cells planned again back from {out / STALE}")
            if sweep.source:
                from sutton_rl.files import atomic_write_bytes

                atomic_write_bytes(out / "sweep.yaml", Path(sweep.source).read_bytes(), "the sweep file's copy")
            progress = None if args.quiet else Progress(len(cells) * sweep.runs,
                                                        label=sweep.name + getattr(backend, "progress_note", ""))
            done = execute(sweep, backend, journal, progress,
                           on_batch=None if on_batch is None else (lambda run: on_batch(run, progress)))
            if progress is not None:
                progress.finish()
        folder.claim_recordings(keys)
        folder.claim_logs()
    results = summarise(done.cells, done.outcomes, sweep.runs)
    best = best_alphas(results)
    paths = write_results(out, sweep, results, best, done)
    print(f"sweep {sweep.name}: {len(cells)} cells, {sweep.runs} runs each; "
          f"{done.new_runs} runs run now, {done.resumed_runs} from the journal"
          + (f", {done.discarded_runs} aborted runs redone" if done.discarded_runs else "")
          + (f", {done.stale_lines} journal lines of other settings ignored" if done.stale_lines else "")
          + (f", {done.torn_lines} torn journal line cut off" if done.torn_lines else ""))
    if done.new_runs:
        rate = done.agent_steps / max(done.wall_s, 1e-9)
        shown = f"{rate / 1e6:.2f} M" if rate >= 1e5 else f"{rate:,.0f}"  # graph mode: thousands per second
        print(f"{done.agent_steps:,} agent steps in {done.wall_s:.1f} s ({shown} agent-steps/s)")
    where = getattr(backend, "batches_by_node", None)
    if where:
        print("ray: batches per node: " + ", ".join(f"{node} {n}" for node, n in sorted(where.items())))
    print(format_best_table(best))
    diverged = [r.key for r in results if r.status == "diverged"]
    if diverged:
        print(f"{len(diverged)} cells diverged (a run's TD error or weights became inf/NaN: the run ended there and "
              f"its trials from there on count as inf): see status in {paths['results_csv']}")
    print(f"results: {paths['results_csv']}, {paths['best_csv']}, {paths['results_json']}")
    if recordings is not None:
        n_files = len(list(recordings.glob("*.mcap")))
        deleted = len(getattr(backend, "deleted_files", ()))
        print(f"recordings: {n_files} MCAP files in {recordings}"
              + (f" ({deleted} left by an interrupted attempt deleted and re-recorded)" if deleted else ""))
        print(f"learning curves and value surfaces (Figures 3-5) of this sweep's cells only (the recordings its "
              f"journal lists): sutton-rl analyze {out} --out {out / 'analysis'}")
    if args.figures:
        print(_figures(folder, sweep, results))
    return EXIT_OK


# ============================================================================ the node


NODE_NAME = "experiment_manager"
NODE_PROG = "sutton-rl experiment_manager"


@dataclass(frozen=True)
class ManagerParams:
    """The experiment manager node's parameters, validated once: the sweep command's options.

    ``threads`` 0 and ``pairs`` 0 mean "not given" (all cores; no pairs to start);
    ``namespaces`` is comma-separated like the command's option; ``ray`` empty means no
    Ray, else the address ``--ray`` takes (``local`` for a Ray instance started here).
    """

    sweep: str
    out: str = ""
    mode: str = "fast"
    threads: int = 0
    fresh: bool = False
    record: bool = True
    pairs: int = 0
    namespaces: str = ""
    discover: bool = False
    ray: str = ""
    trial_timeout: float = 30.0
    clock_dt: float = 0.0
    plan: bool = False
    quiet: bool = False
    figures: bool = True
    allow_large: bool = False

    def __post_init__(self) -> None:
        """Check every field; ``ValueError`` names the parameter, its value and what is allowed."""
        def bad(name: str, allowed: str) -> None:
            raise ValueError(f"parameter {name} = {getattr(self, name)!r} is not allowed; allowed: {allowed}")

        if not self.sweep:
            bad("sweep", "a sweep file, e.g. -p sweep:=sweep_small.yaml (a path, or a name in share/sutton_rl/config)")
        if self.mode not in BACKENDS:
            bad("mode", f"one of {', '.join(sorted(BACKENDS))}")
        if self.threads < 0:
            bad("threads", "an integer >= 1, or 0 for all cores")
        if self.pairs < 0:
            bad("pairs", "an integer >= 1, or 0 for none")
        if not (math.isfinite(self.trial_timeout) and self.trial_timeout > 0):
            bad("trial_timeout", "seconds > 0")
        if not (math.isfinite(self.clock_dt) and 0 <= self.clock_dt <= 3600):
            bad("clock_dt", "seconds in [0, 3600] (0: wall time)")
        if self.ray:
            from sutton_rl.sweep.ray_backend import check_address

            try:
                check_address(self.ray)
            except ValueError:
                bad("ray", "empty (no Ray), local, auto or HOST:PORT (from outside the cluster: sutton-rl sweep "
                         "FILE --submit http://HEAD:8265 --out /ABS/PATH)")

    def options(self, ros_args: Sequence[str]) -> argparse.Namespace:
        """The options :func:`build_parser` would have parsed for the same request."""
        return argparse.Namespace(
            file=self.sweep, out=self.out or None, threads=self.threads or None, fresh=self.fresh, mode=self.mode,
            pairs=self.pairs or None, namespaces=self.namespaces or None, discover=self.discover,
            ray=self.ray or None, trial_timeout=self.trial_timeout, clock_dt=self.clock_dt, record=self.record,
            plan=self.plan, quiet=self.quiet, figures=self.figures, allow_large=self.allow_large,
            ros_args=tuple(ros_args), submit=None, submitted_by=None)


#: Parameter name -> description (types and defaults come from :class:`ManagerParams`;
#: ``record``'s default is the sweep file's ``record``).
PARAMETER_DOCS: dict[str, str] = {
    "sweep": "the sweep file: an absolute path, a path from the working directory, or a name such as "
             "sweep_small.yaml in the installed share/sutton_rl/config",
    "out": "output directory (empty: runs/<sweep name>)",
    "mode": "execution backend: fast (batched in-process runner) or graph (plant/learner node pairs)",
    "threads": "fast mode: cores to use (0: all)",
    "fresh": "first remove the files this sweep wrote into the output directory, those its manifest.json lists "
             "(false: resume)",
    "record": "record every trial as MCAP in <out>/recordings (default: the sweep file's record)",
    "pairs": "graph mode: start this many local plant/learner pairs /w0, /w1, ... (0: none)",
    "namespaces": "graph mode: comma-separated namespaces of running pairs, e.g. /hostA/p0,/hostB/p0",
    "discover": "graph mode: use the pairs found in the ROS domain",
    "ray": "fast mode on Ray: local (a Ray instance started here), auto or HOST:PORT (a running cluster this "
           "machine belongs to); empty: no Ray",
    "trial_timeout": "graph mode: seconds without a trial summary (plus max_steps/200) before a pair is given up",
    "clock_dt": "graph mode with pairs: each pair runs in simulated time, this many seconds a step on its own "
                "<ns>/clock (0: wall time)",
    "plan": "print the cells, runs, an upper bound of agent-steps, memory and MCAP bytes; run nothing",
    "allow_large": "run a sweep larger than the cell or run limit, the free memory or disk",
    "quiet": "no progress line",
    "figures": "draw Figures 6 and 7 at the end",
}


class _ManagerJob:
    """The experiment manager node program's state: its node, parameters and the sweep's outcome.

    The node is a plain ``rclpy`` node (no subclass), so this module imports rclpy only when
    the node program runs: ``sutton-rl sweep`` needs no ROS.
    """

    def __init__(self, ros_args: Sequence[str]) -> None:
        self.ros_args = tuple(ros_args)
        self.params: ManagerParams | None = None
        self.sweep: SweepConfig | None = None
        self.finished = False
        self.exit_status = 0
        self._progress_pub: Any = None

    def make(self, context: Any) -> Any:
        """Create the node, declare and check its parameters, load the sweep (ConfigError/ValueError: exit 2)."""
        import rclpy
        from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
        from std_msgs.msg import String

        node = rclpy.create_node(NODE_NAME, context=context)
        try:
            from sutton_rl.ros.params import declare as declare_parameter

            def declare(name: str, default: Any, **extra: Any) -> Any:
                desc = ParameterDescriptor(description=PARAMETER_DOCS[name], read_only=True, **extra)
                return declare_parameter(node, name, default, desc)

            sweep_name = declare("sweep", "")
            values: dict[str, Any] = {"sweep": sweep_name}
            ManagerParams(sweep=sweep_name)  # a missing sweep file parameter: one line, exit 2
            self.sweep = load_sweep(resolve_config(sweep_name))
            defaults = {f.name: f.default for f in fields(ManagerParams) if f.name != "sweep"}
            defaults["record"] = bool(self.sweep.record)
            for name, default in defaults.items():
                extra: dict[str, Any] = {}
                if name in ("threads", "pairs"):
                    extra["integer_range"] = [IntegerRange(from_value=0, to_value=4096, step=1)]
                elif name == "trial_timeout":
                    extra["floating_point_range"] = [FloatingPointRange(from_value=0.001, to_value=86400.0, step=0.0)]
                elif name == "mode":
                    extra["additional_constraints"] = f"one of {', '.join(sorted(BACKENDS))}"
                values[name] = declare(name, default, **extra)
            self.params = ManagerParams(**values)
            self._progress_pub = node.create_publisher(String, "~/progress", 10)
        except BaseException:
            node.destroy_node()
            raise
        return node

    def spin(self, node: Any, executor: Any, timeout: float) -> None:
        """Run the whole sweep (once); between batches serve the node's services and publish progress."""
        assert self.params is not None and self.sweep is not None
        from std_msgs.msg import String

        def on_batch(run: SweepRun, progress: Progress | None) -> None:
            report = {"sweep": self.sweep.name, "new_runs": run.new_runs, "resumed_runs": run.resumed_runs}
            if progress is not None:
                report.update(done_runs=progress.done, total_runs=progress.total)
            self._progress_pub.publish(String(data=json.dumps(report)))
            executor.spin_once(timeout_sec=0.0)

        node.get_logger().info(f"sweep {self.sweep.name} from {self.sweep.source or self.params.sweep}, "
                               f"mode {self.params.mode}")
        try:
            self.exit_status = run_sweep(self.params.options(self.ros_args), self.sweep, on_batch)
        except KeyboardInterrupt:
            node.get_logger().info("interrupted: every completed run is in the journal; the same command "
                                   "continues from there")
            raise
        finally:
            self.finished = True


def node_main(argv: list[str] | None = None) -> int:
    """``ros2 run sutton_rl experiment_manager --ros-args -p sweep:=FILE [-p mode:=graph -p pairs:=2 ...]``."""
    args = list(sys.argv[1:] if argv is None else argv)
    from rclpy.exceptions import ParameterException
    from rclpy.executors import SingleThreadedExecutor

    from sutton_rl.ros.main import run_node
    from sutton_rl.ros.params import check_command_line

    refused = check_command_line(
        NODE_PROG, args,
        (f"usage: {NODE_PROG} --ros-args -p sweep:=FILE [-p NAME:=VALUE ...]\n"
         "The sweep as a ROS node; its parameters are the options of 'sutton-rl sweep FILE':\n"
         + "\n".join(f"  {name:<14} {doc}" for name, doc in PARAMETER_DOCS.items())),
        unexpected=lambda rest: (f"{NODE_PROG}: unexpected arguments {rest}: the node takes its sweep file as a "
                                 f"parameter (--ros-args -p sweep:={rest[0]}); 'sutton-rl sweep {rest[0]}' is the "
                                 "command-line form"))
    if refused is not None:
        return refused
    job = _ManagerJob(_ros_args(args))
    return run_node(NODE_PROG, args, job.make, SingleThreadedExecutor, spin=job.spin,
                    done=lambda node: job.finished, status=lambda node: job.exit_status,
                    errors=(ConfigError, ValueError, ParameterException), interrupt=True)


if __name__ == "__main__":
    sys.exit(main())
