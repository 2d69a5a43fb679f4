"""``studio tensorboard JOB_ID``: download a train job's TensorBoard logs and launch TensorBoard.

The worker uploads the job's event files as ``tensorboard`` artifacts (at each checkpoint and
at the end; a later upload of a file supersedes the earlier ones). This command downloads the
newest of each into ``<logdir>/job-<id>/`` and runs ``tensorboard --logdir <logdir>`` (or
prints that command with ``--no-launch``). Registered in app/cli.py.
"""

from __future__ import annotations

import argparse
import shlex
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import httpx

from app.http_client import add_connection_args, cli_client, download, exit_for_problem
from app.services.filenames import base_name, newest_per_name

KIND = "tensorboard"


def log_artifacts(c: httpx.Client, job_id: int) -> list[dict[str, Any]]:
    """The newest ``tensorboard`` artifact of each file name of the job."""
    items: list[dict[str, Any]] = []
    cursor = None
    while True:
        params: dict[str, Any] = {"kind": KIND, "limit": 200}
        if cursor:
            params["cursor"] = cursor
        r = c.get(f"jobs/{job_id}/artifacts", params=params)
        exit_for_problem(r)
        page = r.json()
        items.extend(page["items"])
        cursor = page.get("next")
        if not cursor:
            return newest_per_name(items)


def launch_command(logdir: Path) -> list[str]:
    """``tensorboard --logdir DIR``: the installed script, else the module of this Python."""
    exe = shutil.which("tensorboard")
    if exe is None and (Path(sys.executable).parent / "tensorboard").is_file():
        exe = str(Path(sys.executable).parent / "tensorboard")
    head = [exe] if exe else [sys.executable, "-m", "tensorboard.main"]
    return [*head, "--logdir", str(logdir)]


def cmd_tensorboard(args: argparse.Namespace) -> int:
    logdir = Path(args.logdir)
    dest = logdir / f"job-{args.job}"
    with cli_client(args.server, args.token, timeout=120.0) as c:
        arts = log_artifacts(c, args.job)
        if not arts:
            raise SystemExit(f"job {args.job} has no TensorBoard logs (yet): they are uploaded "
                             "with each checkpoint and when the job ends")
        for a in arts:
            name = base_name(a["name"]) or f"events-{a['id']}"
            download(c, f"artifacts/{a['id']}/file", dest / name, exit_for_problem)
    print(f"downloaded {len(arts)} event file(s) of job {args.job} into {dest}",
          file=sys.stderr)
    cmd = launch_command(logdir)
    if args.no_launch:
        print(shlex.join(cmd))
        return 0
    print(f"running: {shlex.join(cmd)}", file=sys.stderr)
    return subprocess.call(cmd)


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser("tensorboard", help="download a train job's TensorBoard logs and launch "
                       "TensorBoard", description="Download the event files of a train job "
                       "into LOGDIR/job-<id>/ and run `tensorboard --logdir LOGDIR`.")
    p.add_argument("job", type=int, metavar="JOB_ID")
    p.add_argument("--logdir", default="tensorboard-logs",
                   help="folder for the logs (default ./tensorboard-logs)")
    p.add_argument("--no-launch", action="store_true",
                   help="download only; print the tensorboard command")
    add_connection_args(p)
    p.set_defaults(func=cmd_tensorboard)
    return p
