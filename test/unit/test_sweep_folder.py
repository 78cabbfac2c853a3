"""The sweep's output folder (issue 18): one writer, a manifest, checked journal lines, stale recordings,
the size before it starts, a full disk while journaling, and what ``sutton-rl sweep --help`` says.

Each test is one measured case of the issue; the module imports only what the old code had too,
the new helpers inside the tests, so each case can be run against the old code.
"""

from __future__ import annotations

import csv
import errno
import json
import os
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from sutton_rl.ros import experiment_manager

ROOT = Path(__file__).resolve().parents[2]
CONFIG = ROOT / "config"


def _sweep_file(tmp_path: Path, name: str = "s.yaml", **over) -> Path:
    d = {
        "name": "t",
        "tasks": [{"experiment": str(CONFIG / "mountain_car.yaml"), "variant": "figure6"}],
        "traces": ["replace"],
        "lambdas": [0.9],
        "alphas": [0.5, 1.0],
        "runs": 2,
        "trials": 3,
        "first_n": 3,
        "max_steps": 400,
        "seed": 7,
        "batch_runs": 4,
        "record": False,
    }
    d.update(over)
    f = tmp_path / name
    f.write_text(yaml.safe_dump(d))
    return f


def _sweep(f: Path, out: Path, *extra: str) -> int:
    return experiment_manager.main([str(f), "--out", str(out), "--quiet", "--no-figures", *extra])


def _err_lines(capsys) -> list[str]:
    return [x for x in capsys.readouterr().err.splitlines() if x.strip()]


# ----------------------------------------------------------------------------- case 3: one writer


def test_a_second_manager_on_one_folder_is_refused_naming_the_holder(tmp_path, capsys):
    f = _sweep_file(tmp_path)
    out = tmp_path / "o"
    holder = subprocess.Popen(
        [sys.executable, "-c", "import sys, time\nfrom sutton_rl.folder_lock import FolderLock\n"
         "lock = FolderLock(sys.argv[1], 'sutton-rl sweep')\nprint('ready', flush=True)\ntime.sleep(120)\n",
         str(out)], cwd=ROOT, env=dict(os.environ, PYTHONPATH=str(ROOT)), stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "ready"
        assert _sweep(f, out) == 2
        (line,) = _err_lines(capsys)
        assert f"PID {holder.pid} on host {socket.gethostname()}" in line and "in use" in line, line
        assert not (out / "journal.jsonl").exists()  # nothing was written
    finally:
        holder.kill()
        holder.wait()
        holder.stdout.close()
    assert _sweep(f, out) == 0  # the kernel released the dead holder's lock


def test_a_reader_never_takes_the_lock_nor_changes_a_torn_journal(tmp_path):
    from sutton_rl.folder_lock import FolderBusy, FolderLock
    from sutton_rl.sweep.journal import Journal, read_journal

    f = _sweep_file(tmp_path)
    out = tmp_path / "o"
    assert _sweep(f, out) == 0
    journal = out / "journal.jsonl"
    with open(journal, "a") as fh:
        fh.write('{"cell": "mountain_car/replace/lambda=0.9/alpha=0.5", "fp": "12')  # a writer still writing
    before = journal.read_bytes()
    with FolderLock(out, "a running sweep"):
        got = read_journal(out)  # no lock needed, none taken
        assert (len(got.records), got.torn) == (4, 1)
        with pytest.raises(FolderBusy, match="a running sweep"):
            Journal(out, "t")  # a writer does need it
    assert journal.read_bytes() == before
    with Journal(out, "t") as j:  # the lock holder cuts the torn line off
        assert j.torn == 1
    assert journal.read_bytes() == before[: before.rindex(b"\n") + 1]


# ----------------------------------------------------------------------------- case 2: --fresh's scope


def test_fresh_removes_only_what_the_sweep_wrote(tmp_path, capsys):
    f = _sweep_file(tmp_path, record=True)
    out = tmp_path / "o"
    (out / "recordings").mkdir(parents=True)
    (out / "recordings" / "other.mcap").write_bytes(b"a user's file")
    (out / "notes.txt").write_text("mine")
    assert _sweep(f, out) == 0
    ours = sorted(p.name for p in (out / "recordings").glob("*.mcap") if p.name != "other.mcap")
    assert len(ours) == 2
    capsys.readouterr()
    assert _sweep(f, out, "--fresh") == 0
    text = capsys.readouterr().out
    assert "4 runs run now, 0 from the journal" in text
    # the journal, 3 tables, the sweep file's copy and the 2 recordings were the sweep's; the rest is kept
    assert "--fresh: removed 7 files this sweep wrote" in text and "kept 2 other files" in text, text
    assert (out / "recordings" / "other.mcap").read_bytes() == b"a user's file"
    assert (out / "notes.txt").read_text() == "mine"
    assert len(list((out / "recordings").glob("*.mcap"))) == 3


def test_a_foreign_file_in_the_way_of_an_output_is_refused_not_overwritten(tmp_path, capsys):
    f = _sweep_file(tmp_path)
    out = tmp_path / "o"
    out.mkdir()
    (out / "results.csv").write_text("a user's table\n")
    for extra in ((), ("--fresh",)):
        assert _sweep(f, out, *extra) == 2
        (line,) = _err_lines(capsys)
        assert "results.csv is in the way" in line, line
        assert (out / "results.csv").read_text() == "a user's table\n"
        assert not (out / "journal.jsonl").exists()


def test_a_folder_of_journal_format_1_is_adopted_and_upgraded(tmp_path, capsys):
    from sutton_rl.sweep.journal import read_journal

    f = _sweep_file(tmp_path, record=True)
    out = tmp_path / "o"
    assert _sweep(f, out) == 0
    # As the old code left it: no manifest, no checksums, format 1.
    (out / "manifest.json").unlink()
    lines = [json.loads(x) for x in (out / "journal.jsonl").read_text().splitlines()]
    for d in lines:
        d.pop("ck")
    lines[0]["format"] = "sutton_rl-sweep-journal/1"
    (out / "journal.jsonl").write_text("".join(json.dumps(d) + "\n" for d in lines))
    (out / "notes.txt").write_text("mine")
    # The user's own files with names like the project's: adopted only what the journal accounts for.
    theirs = ["recordings/my_robot_run_20250101T120000_42.mcap", "recordings/demo_20261224T134811_3819.mcap",
              "figures/sweep_notes.csv", "graph_logs/my_notes.txt"]
    for rel in theirs:
        (out / rel).parent.mkdir(exist_ok=True)
        (out / rel).write_text("theirs")
    capsys.readouterr()
    assert _sweep(f, out) == 0
    text = capsys.readouterr().out
    assert "0 runs run now, 4 from the journal" in text
    (adopted,) = [x for x in text.splitlines() if x.startswith("adopted")]
    assert "format 1" in adopted and "upgraded to format 2" in text
    got = read_journal(out)
    assert got.header["format"] == "sutton_rl-sweep-journal/2" and len(got.records) == 4
    files = json.loads((out / "manifest.json").read_text())["files"]
    assert "results.csv" in files and sum(x.startswith("recordings/") for x in files) == 2
    assert "notes.txt" not in files and not set(theirs) & set(files)
    assert _sweep(f, out, "--fresh") == 0
    assert (out / "notes.txt").read_text() == "mine"
    assert all((out / rel).read_text() == "theirs" for rel in theirs)


def test_fresh_never_removes_a_file_outside_the_folder_a_manifest_names(tmp_path, capsys):
    f = _sweep_file(tmp_path)
    out = tmp_path / "o"
    assert _sweep(f, out) == 0
    victims = [tmp_path / "victim.txt", tmp_path / "victim2.txt"]
    for v in victims:
        v.write_text("keep me")
    doc = json.loads((out / "manifest.json").read_text())
    doc["files"] += ["../victim.txt", str(victims[1])]
    (out / "manifest.json").write_text(json.dumps(doc))
    capsys.readouterr()
    assert _sweep(f, out, "--fresh") == 2
    (line,) = _err_lines(capsys)
    assert "is not a sweep manifest" in line and "not a path inside the folder" in line
    assert all(v.read_text() == "keep me" for v in victims)


# ----------------------------------------------------------------------------- case 4: checked lines


def test_a_hand_edited_or_contradicting_journal_line_is_refused_naming_its_line(tmp_path, capsys):
    f = _sweep_file(tmp_path)
    out = tmp_path / "o"
    assert _sweep(f, out) == 0
    journal = out / "journal.jsonl"
    good = journal.read_text()
    lines = good.splitlines()
    d = json.loads(lines[2])
    edited = json.dumps({**d, "steps": [d["steps"][0] + 2] + d["steps"][1:]})  # one number changed by hand
    journal.write_text("\n".join(lines[:2] + [edited] + lines[3:]) + "\n")
    capsys.readouterr()
    assert _sweep(f, out) == 1
    (line,) = _err_lines(capsys)
    assert "line 3 fails its checksum" in line and "--fresh" in line, line
    # A second line for a run, with other results (checksummed: not a typo, a contradiction).
    from sutton_rl.sweep.journal import _line

    other = _line({k: v for k, v in {**d, "steps": [1, 1, 1]}.items() if k != "ck"})
    journal.write_text(good + other)
    assert _sweep(f, out) == 1
    (line,) = _err_lines(capsys)
    assert f"line {len(lines) + 1} is a second line for run {d['run']}" in line and "line 3" in line, line
    # The same line twice is one run, not two.
    journal.write_text(good + lines[2] + "\n")
    assert _sweep(f, out) == 0
    assert "0 runs run now, 4 from the journal" in capsys.readouterr().out


# ----------------------------------------------------------------------------- case 5: stale recordings


def test_after_a_grid_change_analyze_of_the_folder_draws_exactly_the_cells_of_results_csv(tmp_path, capsys):
    from sutton_rl.apps import analyze

    out = tmp_path / "o"
    assert _sweep(_sweep_file(tmp_path, record=True), out) == 0
    capsys.readouterr()
    assert _sweep(_sweep_file(tmp_path, record=True, alphas=[0.5, 0.7]), out) == 0
    text = capsys.readouterr().out
    (moved,) = [x for x in text.splitlines() if x.startswith("moved")]
    assert "1 recordings" in moved and "alpha_1.0" in moved and str(out / "stale") in moved
    assert len(list((out / "recordings").glob("*.mcap"))) == 2 and len(list((out / "stale").glob("*.mcap"))) == 1
    (printed,) = [x for x in text.splitlines() if "sutton-rl analyze" in x]
    assert f"sutton-rl analyze {out} " in printed and "journal lists" in printed
    with open(out / "results.csv") as fh:
        want = {(r["trace"], float(r["lam"]), float(r["alpha"])) for r in csv.DictReader(fh)}
    assert want == {("replace", 0.9, 0.5), ("replace", 0.9, 0.7)}
    for target in (out, out / "recordings"):  # the folder, or the recordings as the old command named them
        fig = tmp_path / f"fig_{target.name}"
        assert analyze.main([str(target), "--out", str(fig), "--figures", "sweep"]) == 0
        with open(fig / "sweep_mountain_car.csv") as fh:
            drawn = {(r["trace"], float(r["lambda"]), float(r["alpha"])) for r in csv.DictReader(fh)}
        assert drawn == want
        err = capsys.readouterr().err
        assert "left out 1 files" in err and "stale/" in err
    # The grid back as it was: the α = 1.0 recording comes back from stale/, the α = 0.7 one goes there.
    assert _sweep(_sweep_file(tmp_path, record=True), out) == 0
    assert "1 recordings of cells planned again back from" in capsys.readouterr().out
    names = sorted(p.name for p in (out / "recordings").glob("*.mcap"))
    assert len(names) == 2 and any("alpha_1.0" in n for n in names) and not any("alpha_0.7" in n for n in names)


# ----------------------------------------------------------------------------- case 7: the size first


def test_plan_of_a_ten_million_cell_grid_answers_in_two_seconds_with_its_refusal(tmp_path, capsys):
    f = _sweep_file(tmp_path, lambdas=[i / 10_000 for i in range(10_000)], alphas=[(i + 1) / 1000 for i in range(1000)],
                    runs=30, trials=20, max_steps=5000, record=True)
    t = time.perf_counter()
    rc = experiment_manager.main([str(f), "--plan", "--out", str(tmp_path / "o")])
    wall = time.perf_counter() - t
    out, err = capsys.readouterr()
    assert wall < 2.0, wall
    assert rc == 2 and "10,000,000 cells, 300,000,000 runs" in out and "agent-steps" in out and "MCAP" in out
    assert "memory" in out and "--allow-large" in err and "100,000" in err
    # runs: 10^12 without --plan: refused in one line before anything is built or written.
    g = _sweep_file(tmp_path, name="runs.yaml", alphas=[0.5], runs=10**12)
    t = time.perf_counter()
    assert _sweep(g, tmp_path / "o2") == 2
    assert time.perf_counter() - t < 2.0
    (line,) = _err_lines(capsys)
    assert "1,000,000,000,000 runs" in line and "--allow-large" in line
    assert not (tmp_path / "o2").exists()


def test_every_shipped_sweep_passes_the_size_check_and_memory_and_disk_are_checked(tmp_path):
    from sutton_rl.sweep.size import refusal, sweep_size
    from sutton_rl.sweep.spec import load_sweep

    # docs/SWEEPS.md: every shipped sweep runs on a machine with this much memory and disk free
    # (stated, not this machine's: a test that depends on the free disk fails where it is short).
    memory, disk = 8 * 2**30, 32 * 10**9
    bounds = {}
    for f in sorted(CONFIG.glob("sweep_*.yaml")):
        s = load_sweep(f)
        size = sweep_size(s, s.record)
        bounds[f.name] = size.mcap_bytes
        assert refusal(size, tmp_path / s.name, memory=memory, disk=disk) is None, f.name
    largest = max(bounds, key=bounds.get)  # docs/SWEEPS.md names it and its bound
    assert (largest, round(bounds[largest] / 1e9)) == ("sweep_figure6_puddle_world.yaml", 24), bounds
    s = load_sweep(CONFIG / "sweep_small.yaml")
    size = sweep_size(s, True)
    assert "memory" in refusal(size, tmp_path, memory=size.memory_bytes - 1)
    assert "--no-record" in refusal(size, tmp_path, disk=size.mcap_bytes - 1)
    assert refusal(sweep_size(s, False), tmp_path, disk=0) is None  # nothing recorded, no disk bound
    assert refusal(size, tmp_path) is None  # this machine's free memory and disk, read (sweep_small: 13 MB)


# ----------------------------------------------------------------------------- case 11: the help


def test_sweep_help_describes_the_journal_fresh_and_the_exit_codes(capsys):
    with pytest.raises(SystemExit) as done:
        experiment_manager.main(["--help"])
    assert done.value.code == 0
    text = " ".join(capsys.readouterr().out.split())
    for words in ("journal.jsonl", "checksum", "--fresh removes only the files manifest.json lists",
                  "exit status: 0 done; 1", "2 refused before anything ran", "3 an output could not be written",
                  "--allow-large", "sutton_rl.lock"):
        assert words in text, words


# ----------------------------------------------------------------------------- case 6: a full disk


def _results(out: Path) -> str:
    return (out / "results.csv").read_text()


def test_a_journal_write_that_fails_leaves_no_torn_line_and_the_resume_is_exact(tmp_path, monkeypatch, capsys):
    """Fault injection: the journal's write gets half its bytes out, then ENOSPC."""
    from sutton_rl.sweep import journal as journal_mod

    f = _sweep_file(tmp_path, runs=6, batch_runs=2)
    straight = tmp_path / "straight"
    assert _sweep(f, straight) == 0
    out = tmp_path / "o"
    real_write = os.write
    calls = {"n": 0}

    def failing_write(fd, data):
        calls["n"] += 1
        if calls["n"] == 3:  # the third batch: part of it out, then the disk is full
            real_write(fd, bytes(data[: len(data) // 2]))
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real_write(fd, data)

    monkeypatch.setattr(journal_mod.os, "write", failing_write)
    capsys.readouterr()
    assert _sweep(f, out) == 3
    monkeypatch.undo()
    (line,) = _err_lines(capsys)
    assert str(out / "journal.jsonl") in line and "bytes free" in line and "resume" in line, line
    text = (out / "journal.jsonl").read_text()
    assert text.endswith("\n") and len(text.splitlines()) == 1 + 2 * 2  # header + two whole batches
    assert _sweep(f, out) == 0
    assert "8 runs run now, 4 from the journal" in capsys.readouterr().out
    assert _results(out) == _results(straight)


def test_a_full_tmpfs_while_journaling_is_one_line_and_the_resume_is_exact(tmp_path, capsys):
    f = _sweep_file(tmp_path, runs=40, batch_runs=2, alphas=[0.5, 1.0, 1.5], trials=5, first_n=5)
    straight = tmp_path / "straight"
    assert _sweep(f, straight) == 0
    disk = tmp_path / "disk"
    disk.mkdir()
    if shutil.which("mount") is None:
        pytest.skip("no mount command")
    res = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=256k", "tmpfs", str(disk)], capture_output=True, text=True)
    if res.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {res.stderr.strip()}")
    try:
        page = os.statvfs(disk).f_frsize
        filler = disk / "filler"
        # Room for the lock, manifest, journal header and sweep file (a page each, one more while the manifest
        # is replaced), and a few pages of the journal's 120 lines (about 9 pages).
        filler.write_bytes(b"\0" * (shutil.disk_usage(disk).free - 9 * page))
        out = disk / "o"
        capsys.readouterr()
        rc = _sweep(f, out)
        lines = _err_lines(capsys)
        assert rc == 3 and len(lines) == 1, lines
        assert "journal" in lines[0] and "No space left on device" in lines[0] and "bytes free" in lines[0]
        from sutton_rl.sweep.journal import read_journal

        got = read_journal(out)  # every line whole and checked
        assert got.torn == 0 and 0 < len(got.records) < 120
        assert (out / "journal.jsonl").read_bytes().endswith(b"\n")
        filler.unlink()
        assert _sweep(f, out) == 0
        assert f"{len(got.records)} from the journal" in capsys.readouterr().out
        assert _results(out) == _results(straight)
    finally:
        subprocess.run(["umount", "-l", str(disk)], check=False)


def test_the_demo_refuses_a_folder_another_writer_holds(tmp_path, capsys):
    from sutton_rl.apps import demo
    from sutton_rl.folder_lock import FolderLock

    with FolderLock(tmp_path / "demo", "sutton-rl sweep"):
        assert demo.main(["--out", str(tmp_path / "demo"), "--inprocess", "--trials", "1"]) == 2
    (line,) = _err_lines(capsys)
    assert f"PID {os.getpid()} on host {socket.gethostname()}" in line, line


def test_an_unwritable_out_a_step_limit_out_of_range_and_a_disk_too_small_to_record_are_one_line(tmp_path, capsys):
    from small_disk import small_tmpfs

    f = _sweep_file(tmp_path)
    (tmp_path / "a_file").write_text("x")
    assert _sweep(f, tmp_path / "a_file" / "out") == 2  # its folder cannot be made: one line, no traceback
    (line,) = _err_lines(capsys)
    assert "cannot write the folder's lock file" in line and "a_file" in line
    assert _sweep(_sweep_file(tmp_path, max_steps=10**20), tmp_path / "big") == 2
    (line,) = _err_lines(capsys)
    assert "max_steps" in line and "[1, 1000000000]" in line
    with small_tmpfs(tmp_path / "tiny_disk", 600 * 1024) as disk:  # under a recording's 1 MiB minimum
        assert _sweep(_sweep_file(tmp_path, record=True), disk / "o", "--allow-large") == 3
        (line,) = _err_lines(capsys)
        assert "bytes free; a recording needs at least" in line
