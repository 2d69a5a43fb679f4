"""``studio train``: submit a train job (or follow one) and show its progress as a bar.

Everything goes through the REST API (app/http_client.py), so it works against any server.
Registered in app/cli.py with ``cli_train.add_parser(sub)``; also runnable as
``python -m app.cli_train``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any, TextIO

import httpx

from app.http_client import (
    add_connection_args,
    cli_client,
    exit_for_problem,
)

FINAL = ("succeeded", "failed", "cancelled")
BAR_WIDTH = 30


def skill_ids(c: httpx.Client, refs: list[str]) -> tuple[list[int], set[str]]:
    """Skill ids from ids or names; also the robots of those skills."""
    by_name: dict[str, dict[str, Any]] = {}
    cursor = None
    while True:
        params: dict[str, Any] = {"limit": 200}
        if cursor:
            params["cursor"] = cursor
        r = c.get("skills", params=params)
        exit_for_problem(r)
        page = r.json()
        for s in page["items"]:
            by_name[s["name"]] = s
            by_name[str(s["id"])] = s
        cursor = page.get("next")
        if not cursor:
            break
    ids, robots = [], set()
    for ref in refs:
        skill = by_name.get(ref)
        if skill is None:
            names = sorted(k for k in by_name if not k.isdigit())
            raise SystemExit(f"no skill {ref!r} (have: {names})")
        ids.append(int(skill["id"]))
        robots.add(skill["robot"])
    return ids, robots


def build_config(args: argparse.Namespace, robot: str) -> dict[str, Any]:
    cfg: dict[str, Any] = {}
    if args.config:
        cfg = json.loads(Path(args.config).read_text())
        if not isinstance(cfg, dict):
            raise SystemExit("--config must hold a JSON object")
    cfg.setdefault("robot", robot)
    for key in ("num_envs", "iterations", "seed", "root", "action_mode", "checkpoint_interval",
                "device"):
        value = getattr(args, key)
        if value is not None:
            cfg[key] = value
    return cfg


def render(job: dict[str, Any], metrics: dict[str, float] | None, total: int | None) -> str:
    """One progress line: bar, iteration, success rate, target error, speed, status."""
    frac = float(job.get("progress") or 0.0)
    filled = int(round(frac * BAR_WIDTH))
    bar = "#" * filled + "-" * (BAR_WIDTH - filled)
    parts = [f"job {job['id']} [{bar}] {100 * frac:5.1f}%"]
    if metrics is not None:
        it = metrics.get("_iteration")
        parts.append(f"it {it}/{total}" if total else f"it {it}")
        if "success_rate" in metrics:
            parts.append(f"SR {metrics['success_rate']:.2f}")
        if "target_error_m" in metrics:
            parts.append(f"err {100 * metrics['target_error_m']:.1f} cm")
        if "env_steps_per_s" in metrics:
            parts.append(f"{metrics['env_steps_per_s']:.0f} steps/s")
    parts.append(job["status"])
    return "  ".join(parts)


def follow(c: httpx.Client, job_id: int, out: TextIO, poll_s: float = 1.0) -> dict[str, Any]:
    """Poll the job and its metrics until it is final, redrawing the progress line."""
    last_it = None
    latest: dict[str, float] | None = None
    tty = out.isatty()
    last_line = ""
    while True:
        r = c.get(f"jobs/{job_id}")
        exit_for_problem(r)
        job = r.json()
        params = {"after": last_it} if last_it is not None else {}
        r = c.get(f"jobs/{job_id}/metrics", params=params)
        exit_for_problem(r)
        items = r.json()["items"]
        if items:
            last_it = items[-1]["iteration"]
            latest = {**items[-1]["values"], "_iteration": last_it}
        total = (job.get("config") or {}).get("iterations")
        line = render(job, latest, total)
        if line != last_line:
            out.write(("\r" + line) if tty else (line + "\n"))
            out.flush()
            last_line = line
        if job["status"] in FINAL:
            if tty:
                out.write("\n")
            if job["status"] == "failed":
                out.write(f"failed: {job.get('error')}\n")
            return job
        time.sleep(poll_s)


def cmd_train(args: argparse.Namespace) -> int:
    with cli_client(args.server, args.token) as c:
        if args.follow is not None:
            job = follow(c, args.follow, sys.stderr, args.poll)
        else:
            if not args.skill:
                raise SystemExit("give --skill (id or name, repeatable) or --follow JOB_ID")
            ids, robots = skill_ids(c, args.skill)
            if len(robots) > 1 and not args.robot:
                raise SystemExit(f"the skills are for different robots: {sorted(robots)}")
            cfg = build_config(args, args.robot or next(iter(robots)))
            r = c.post("jobs", json={"kind": "train", "skill_ids": ids, "config": cfg})
            exit_for_problem(r)
            job = r.json()
            print(f"submitted train job {job['id']}", file=sys.stderr)
            if args.no_follow:
                print(json.dumps(job))
                return 0
            job = follow(c, job["id"], sys.stderr, args.poll)
        print(json.dumps({"id": job["id"], "status": job["status"],
                          "result": job.get("result")}))
        return 0 if job["status"] == "succeeded" else 1


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser("train", help="train a policy for some skills (a train job)",
                       description="Submit a train job and show its progress bar until it "
                       "ends (or --follow an existing job). Prints the job as JSON at the end.")
    add_connection_args(p)
    p.add_argument("--skill", action="append", default=[], help="skill id or name (repeat)")
    p.add_argument("--robot", default=None, help="default: the skills' robot")
    p.add_argument("--config", default=None, help="JSON file with the train config")
    p.add_argument("--num-envs", dest="num_envs", type=int, default=None)
    p.add_argument("--iterations", type=int, default=None)
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--root", choices=["floating", "fixed"], default=None)
    p.add_argument("--action-mode", dest="action_mode", choices=["default", "residual"],
                   default=None)
    p.add_argument("--checkpoint-interval", dest="checkpoint_interval", type=int, default=None)
    p.add_argument("--device", choices=["cpu", "cuda"], default=None)
    p.add_argument("--follow", type=int, default=None, metavar="JOB_ID")
    p.add_argument("--no-follow", action="store_true", help="submit and exit")
    p.add_argument("--poll", type=float, default=1.0, help="seconds between updates")
    p.set_defaults(func=cmd_train)
    return p


def main(argv: list[str] | None = None) -> int:
    """``studio train ...`` through the one CLI parser."""
    from app.cli import main as studio_main

    return studio_main(["train", *(argv if argv is not None else sys.argv[1:])])


if __name__ == "__main__":
    sys.exit(main())
