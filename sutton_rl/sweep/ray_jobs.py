"""A sweep submitted to a Ray cluster as a Ray job: ``sutton-rl sweep FILE --submit http://HEAD:8265 --out /ABS``.

Ray's way to run long work on a remote cluster (Ray Client, ``ray://``, is retired: its
workload ends when its connection drops).  :func:`submit` validates the sweep file here,
uploads it (with the experiment files it names by relative path) as the job's working
folder, and submits with :class:`ray.job_submission.JobSubmissionClient` the entrypoint
:func:`entrypoint` builds: ``python -m sutton_rl.apps.cli sweep FILE --out /ABS --ray auto``,
i.e. the manager runs on the head, in fast mode on the cluster, with its journal in
``--out``.  Then it prints the job id, follows the job's logs to this terminal and returns
the job's status as an exit status.

``--out`` must be an absolute path on the head (or storage the nodes share): the job's
working folder is replaced and deleted by Ray.  The results come back with e.g. ``rsync -a
HEAD:/ABS/ ./local/``.  ``ray job stop`` sends the manager SIGTERM (SIGKILL 3 s later): every
batch already journaled is on disk, and the same submission resumes from there.

Ray is imported only in :func:`submit`.
"""

from __future__ import annotations

import asyncio
import logging
import os
import shlex
import shutil
import sys
import tempfile
from collections.abc import Callable, Sequence
from pathlib import Path

import yaml

from sutton_rl import __version__, contract
from sutton_rl.sweep.spec import SweepError, load_sweep

#: How to install Ray for this package.
EXTRA = 'pip install "sutton_rl[ray]"'
#: ``--submitted-by``'s value: the submitting machine's sutton_rl and contract versions.
SUBMITTER = f"{__version__}/{contract.CONTRACT_VERSION}"


def other_submitter(submitted_by: str) -> str | None:
    """Why a submitted job's manager refuses to run: another sutton_rl submitted it (None: the same)."""
    if submitted_by == SUBMITTER:
        return None
    theirs = submitted_by.split("/", 1) + ["?"]
    mine = SUBMITTER.split("/", 1)
    return (f"the submitting machine runs sutton_rl {theirs[0]} (contract version {theirs[1]}); this head runs "
            f"sutton_rl {mine[0]} (contract version {mine[1]}): install the same sutton_rl on every node and on "
            "the submitting machine")


def check_submit(address: str, out: str | None) -> None:
    """``ValueError`` (one line) unless ``address`` is a job server's URL and ``out`` an absolute path."""
    if not address.startswith(("http://", "https://")) or len(address.split("://", 1)[1]) == 0:
        raise ValueError(f"--submit {address!r} is not allowed; allowed: the head's job server, "
                         "http://HEAD:8265 (its dashboard's address)")
    if not out or not os.path.isabs(out):
        raise ValueError(f"--submit needs --out as an absolute path on the head (or storage the nodes share), e.g. "
                         f"--out /data/runs/sweep; got {out!r}: the job's working folder is replaced and deleted by "
                         "Ray")


def working_dir(sweep_file: Path, into: Path) -> str:
    """Copy the sweep file and the experiment files it names by relative path into ``into``; the file's path there.

    The layout under the common folder of those files is kept, so the relative paths still
    hold.  An absolute experiment path is left as it is (it must exist on the head).
    """
    sweep_file = sweep_file.resolve()
    raw = yaml.safe_load(sweep_file.read_text(encoding="utf-8")) or {}
    files = [sweep_file]
    for t in raw.get("tasks") or []:
        exp = str(t.get("experiment", "")) if isinstance(t, dict) else ""
        if exp and not os.path.isabs(exp):
            files.append((sweep_file.parent / exp).resolve())
    root = Path(os.path.commonpath([str(f.parent) for f in files]))
    for f in files:
        dest = into / f.relative_to(root)
        dest.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(f, dest)
    return str(sweep_file.relative_to(root))


def entrypoint(sweep_rel: str, out: str, options: Sequence[str] = ()) -> str:
    """The job's command: the manager on the head, fast mode on the cluster (``--ray auto``)."""
    return shlex.join(["python", "-m", "sutton_rl.apps.cli", "sweep", sweep_rel, "--out", out, "--ray", "auto",
                       "--submitted-by", SUBMITTER, *options])


#: Job status -> exit status of ``--submit`` (a failed job: the manager's own status when Ray has it).
STATUS_EXIT = {"SUCCEEDED": 0, "STOPPED": 1, "FAILED": 1}


def submit(address: str, sweep_file: str | Path, out: str, options: Sequence[str] = (),
           say: Callable[[str], None] | None = None) -> int:
    """Submit the sweep as a Ray job, follow its logs, return its exit status (:class:`SweepError`: one line)."""
    say = say or (lambda line: print(line, flush=True))
    load_sweep(sweep_file)  # a bad file is refused here, before anything is submitted
    try:
        from ray.job_submission import JobSubmissionClient
    except ModuleNotFoundError as exc:
        raise SweepError(f"--submit needs Ray's job client, which is not installed here (Python module {exc.name}): "
                         f"{EXTRA}") from None
    for name in ("ray", *(n for n in logging.root.manager.loggerDict if n.startswith("ray."))):
        logging.getLogger(name).setLevel(logging.WARNING)  # Ray's notes on uploads and sockets: not the user's
    with tempfile.TemporaryDirectory(prefix="sutton_rl-job-") as tmp:
        rel = working_dir(Path(sweep_file), Path(tmp))
        command = entrypoint(rel, out, options)
        try:
            client = JobSubmissionClient(address)
            job_id = client.submit_job(entrypoint=command, runtime_env={"working_dir": tmp},
                                       metadata={"program": "sutton-rl sweep", "sutton_rl": __version__})
        except Exception as exc:  # noqa: BLE001 - connection refused, authentication, a bad head: one line
            raise SweepError(f"--submit {address}: {_one_line(exc)}") from None
    say(f"submitted Ray job {job_id} to {address}: {command}")
    say(f"results in {out} on the head; follow: ray job logs --address {address} -f {job_id}; "
        f"stop: ray job stop --address {address} {job_id}")
    try:
        asyncio.run(_follow(client, job_id))
    except KeyboardInterrupt:
        say(f"stopped following; job {job_id} goes on (ray job stop --address {address} {job_id} stops it)")
        return 130
    info = client.get_job_info(job_id)
    status = str(getattr(info.status, "value", info.status))
    code = getattr(info, "driver_exit_code", None)
    say(f"Ray job {job_id}: {status}" + (f" (exit status {code})" if code is not None else "")
        + (f": {(info.message or '').splitlines()[0]}" if status != "SUCCEEDED" and info.message else "")
        + ("; submit the same again to resume from the journal" if status != "SUCCEEDED" else ""))
    if status == "FAILED" and isinstance(code, int) and 0 < code < 256:
        return code
    return STATUS_EXIT.get(status, 1)


async def _follow(client: object, job_id: str) -> None:
    async for lines in client.tail_job_logs(job_id):  # type: ignore[attr-defined]
        sys.stdout.write(lines)
        sys.stdout.flush()


def _one_line(exc: BaseException) -> str:
    text = [ln for ln in str(exc).strip().splitlines() if ln.strip()]
    return f"{type(exc).__name__}: {text[-1] if text else ''}"[:400]
