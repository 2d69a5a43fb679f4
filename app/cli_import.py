"""``studio import``: upload a motion file or a video as a demo over REST (any server)."""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

import httpx

TOKEN_ENV = "STUDIO_TOKEN"


def _token(args: argparse.Namespace) -> str | None:
    if args.token or os.environ.get(TOKEN_ENV):
        return args.token or os.environ.get(TOKEN_ENV)
    from app.settings import get_settings

    path = get_settings().data_dir / "admin-token"
    return path.read_text().strip() if path.is_file() else None


def cmd_import(args: argparse.Namespace) -> int:
    path = Path(args.file)
    if not path.is_file():
        print(f"studio import: {path} is not a file", file=sys.stderr)
        return 2
    token = _token(args)
    if not token:
        print("studio import: no token (--token, $STUDIO_TOKEN or <data dir>/admin-token)",
              file=sys.stderr)
        return 2
    data = {"name": args.name or path.stem}
    for key in ("robot", "fps", "format"):
        value = getattr(args, key)
        if value is not None:
            data[key] = str(value)
    url = args.server.rstrip("/") + "/api/v1/demos"
    try:
        with open(path, "rb") as f:
            resp = httpx.post(url, data=data, files={"file": (path.name, f)},
                              headers={"Authorization": f"Bearer {token}"}, timeout=600)
    except httpx.HTTPError as exc:
        print(f"studio import: cannot reach {args.server}: {exc}", file=sys.stderr)
        return 1
    if resp.status_code >= 400:
        try:
            detail = resp.json().get("detail", resp.text)
        except ValueError:
            detail = resp.text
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
    p.add_argument("--server", default=os.environ.get("STUDIO_SERVER", "http://127.0.0.1:8000"))
    p.add_argument("--token", default=None, help=f"coach/admin token (default ${TOKEN_ENV})")
    p.add_argument("--json", action="store_true", help="print the demo as JSON")
    p.set_defaults(func=cmd_import)
    return p
