"""``studio evaluate``: evaluate a checkpoint (an evaluate job) and print SR, GSR and errors.

Everything goes through the REST API (POST /checkpoints/{id}/evaluate, then the job), so it
works against any server. Registered in app/cli.py with ``cli_evaluate.add_parser(sub)``; also
runnable as ``python -m app.cli_evaluate``.
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any, TextIO

from app.cli_train import follow, skill_ids
from app.http_client import (
    add_connection_args,
    cli_client,
    exit_for_problem,
)


def _cm(x: float | None) -> str:
    return "-" if x is None else f"{100 * x:.1f} cm"


def summary(report: dict[str, Any], out: TextIO) -> None:
    """A short table: one line per skill, then the whole library."""
    out.write(f"{'skill':32} {'SR':>5} {'GSR':>5} {'err mean':>9} {'err p90':>9} {'falls':>6}\n")
    for s in report.get("skills", []):
        out.write(f"{s['name'][:32]:32} {s['sr']:5.2f} {s['gsr']:5.2f} "
                  f"{_cm(s['target_error_mean_m']):>9} {_cm(s['target_error_p90_m']):>9} "
                  f"{s['fall_rate']:6.2f}\n")
    out.write(f"{'all':32} {report['sr']:5.2f} {report['gsr']:5.2f} "
              f"{_cm(report['target_error_mean_m']):>9} {_cm(report['target_error_p90_m']):>9} "
              f"{report['fall_rate']:6.2f}\n")


def sweep_summary(result: dict[str, Any], out: TextIO) -> None:
    """The robustness table: one line per property, factor and skill."""
    out.write(f"{'property':12} {'factor':>6} {'skill':24} {'rule':8} {'rule SR':>7} "
              f"{'SR':>5}\n")
    for r in result.get("rows", []):
        rule = r.get("object_success_rate")
        out.write(f"{r['property']:12} {r['factor']:6.2f} {r['skill'][:24]:24} "
                  f"{r['rule']:8} {'-' if rule is None else f'{rule:.2f}':>7} "
                  f"{r['sr']:5.2f}\n")


def throws_summary(result: dict[str, Any], out: TextIO) -> None:
    """Hit rate, chosen skills, misses by reason, prediction error by time to contact."""
    out.write(f"throws {result['throws']}  hit rate {result['hit_rate']:.2f}  SR "
              f"{result['sr']:.2f}  contact error {_cm(result['contact_error_mean_m'])}  "
              f"falls {result['fall_rate']:.2f}\n")
    out.write("chosen: " + ", ".join(f"{k} {v}" for k, v in result["chosen"].items()) + "\n")
    out.write("misses: " + ", ".join(f"{k} {v}" for k, v in result["misses"].items()) + "\n")
    for b in result["prediction_error_by_ttc"]:
        if b["n"]:
            out.write(f"  time to contact {b['ttc_from_s']:.1f}-{b['ttc_to_s']:.1f} s: "
                      f"prediction error {_cm(b['mean_m'])} (n {b['n']})\n")


def cmd_evaluate(args: argparse.Namespace) -> int:
    with cli_client(args.server, args.token) as c:
        body: dict[str, Any] = {}
        if args.skill:
            body["skill_ids"], _ = skill_ids(c, args.skill)
        for key in ("episodes", "tolerance_m", "widen", "num_envs", "seed"):
            value = getattr(args, key)
            if value is not None:
                body[key] = value
        if args.randomize:
            body["randomize"] = True
        if args.sweep:
            body["mode"] = "sweep"
        if args.throws is not None:
            body["mode"] = "throws"
            throws: dict[str, Any] = {"throws": args.throws, "bounce": args.bounce}
            if args.speed:
                throws["speed"] = args.speed
            if args.distance:
                throws["distance"] = args.distance
            body["throws"] = throws
        r = c.post(f"checkpoints/{args.checkpoint}/evaluate", json=body)
        exit_for_problem(r)
        job = r.json()
        print(f"submitted evaluate job {job['id']}", file=sys.stderr)
        if args.no_follow:
            print(json.dumps(job))
            return 0
        job = follow(c, job["id"], sys.stderr, args.poll)
        if job["status"] == "succeeded" and job.get("result"):
            show = throws_summary if args.throws is not None else \
                sweep_summary if args.sweep else summary
            show(job["result"], sys.stderr)
        print(json.dumps({"id": job["id"], "status": job["status"],
                          "result": job.get("result")}))
        return 0 if job["status"] == "succeeded" else 1


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser("evaluate", help="evaluate a checkpoint: SR, GSR, target errors",
                       description="Submit an evaluate job for a checkpoint, follow it, print "
                       "a per-skill table (stderr) and the job with its report as JSON.")
    add_connection_args(p)
    p.add_argument("--checkpoint", type=int, required=True, help="checkpoint id")
    p.add_argument("--skill", action="append", default=[],
                   help="skill id or name (repeat; default: all the checkpoint's skills)")
    p.add_argument("--episodes", type=int, default=None, help="targets per skill and region")
    p.add_argument("--tolerance", dest="tolerance_m", type=float, default=None,
                   help="hit tolerance in metres (default 0.1)")
    p.add_argument("--widen", type=float, default=None, help="GSR region factor (default 2)")
    p.add_argument("--num-envs", dest="num_envs", type=int, default=None)
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--randomize", action="store_true", help="keep pushes etc. on")
    p.add_argument("--sweep", action="store_true", help="robustness sweep: replay under "
                   "scaled ball radius, density and restitution (sweep.csv artifact)")
    p.add_argument("--throws", type=int, default=None, metavar="N",
                   help="throw N balls at the library (the planner picks and times the "
                   "skill): hit rate, misses by reason (throws.json artifact)")
    p.add_argument("--speed", type=float, nargs=2, metavar=("LOW", "HIGH"), default=None,
                   help="throws: launch speed range, m/s (default 3 6)")
    p.add_argument("--distance", type=float, nargs=2, metavar=("NEAR", "FAR"), default=None,
                   help="throws: launcher distance range, m (default 1.5 3)")
    p.add_argument("--bounce", action="store_true", help="throws: bounce once on the way")
    p.add_argument("--no-follow", action="store_true", help="submit and exit")
    p.add_argument("--poll", type=float, default=1.0, help="seconds between updates")
    p.set_defaults(func=cmd_evaluate)
    return p


def main(argv: list[str] | None = None) -> int:
    """``studio evaluate ...`` through the one CLI parser."""
    from app.cli import main as studio_main

    return studio_main(["evaluate", *(argv if argv is not None else sys.argv[1:])])


if __name__ == "__main__":
    sys.exit(main())
