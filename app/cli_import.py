"""``studio import``: upload a motion file or a video as a demo over REST (any server), with
the shared client of app/http_client.py."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import httpx

from app.http_client import (
    TOKEN_ENV,
    add_connection_args,
    api_client,
    find_token,
    problem_of,
)


def cmd_import(args: argparse.Namespace) -> int:
    path = Path(args.file)
    if not path.is_file():
        print(f"studio import: {path} is not a file", file=sys.stderr)
        return 2
    token = find_token(args.token)
    if not token:
        print("studio import: no token (--token, $STUDIO_TOKEN or <data dir>/admin-token)",
              file=sys.stderr)
        return 2
    data = {"name": args.name or path.stem}
    for key in ("robot", "fps", "format"):
        value = getattr(args, key)
        if value is not None:
            data[key] = str(value)
    try:
        with api_client(args.server, token, timeout=600) as c, open(path, "rb") as f:
            resp = c.post("demos", data=data, files={"file": (path.name, f)})
    except httpx.HTTPError as exc:
        print(f"studio import: cannot reach {args.server}: {exc}", file=sys.stderr)
        return 1
    if resp.status_code >= 400:
        detail, _ = problem_of(resp)
        print(f"studio import: refused ({resp.status_code}): {detail}", file=sys.stderr)
        return 1
    demo = resp.json()
    print(json.dumps(demo, indent=2) if args.json else
          f"demo {demo['id']} ({demo['kind']}, {demo['frame_count']} frames at "
          f"{demo['fps']:g} fps)" + (f", motion {demo['motion_id']}" if demo["motion_id"] else ""))
    return 0


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser("import", help="upload a motion file or a video as a demo",
                       description="Upload FILE to POST /api/v1/demos. With --format (g1_csv, "
                       "ballplay_pt, npz) it is imported as a motion; without, it is a video.")
    p.add_argument("file", help="motion file or video")
    p.add_argument("--format", choices=["g1_csv", "ballplay_pt", "npz"], default=None)
    p.add_argument("--robot", default=None, help="robot name (humanoid, humanoid_racket, g1)")
    p.add_argument("--fps", type=float, default=None, help="frame rate when the file lacks it")
    p.add_argument("--name", default=None, help="demo name (default: the file name)")
    add_connection_args(p, f"coach/admin token (default ${TOKEN_ENV})")
    p.add_argument("--json", action="store_true", help="print the demo as JSON")
    p.set_defaults(func=cmd_import)
    return p
