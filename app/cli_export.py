"""``studio export CHECKPOINT_ID -o policy.onnx``: download a checkpoint's policy as ONNX.

The server exports it once (GET /checkpoints/{id}/onnx) and keeps the file; the command
streams it to disk and prints a summary of the deployment metadata it carries. Registered in
app/cli.py with ``cli_export.add_parser(sub)``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from app.http_client import add_connection_args, cli_client, download, exit_for_problem


def cmd_export(args: argparse.Namespace) -> int:
    from skills.train.export import read_metadata

    out = Path(args.output or f"policy-c{args.checkpoint}.onnx")
    with cli_client(args.server, args.token, timeout=300.0) as c:
        size = download(c, f"checkpoints/{args.checkpoint}/onnx", out, exit_for_problem)
    meta = read_metadata(out)
    joints = meta.get("joint_names", "").split(",")
    print(f"wrote {out} ({size} bytes): robot {meta.get('robot')}, {len(joints)} joints, "
          f"{meta.get('observation_dim')} observations, {meta.get('control_rate_hz')} Hz, "
          f"action mode {meta.get('action_mode')}", file=sys.stderr)
    if meta.get("metadata_note"):
        print(f"note: {meta['metadata_note']}", file=sys.stderr)
    print(json.dumps({"checkpoint_id": args.checkpoint, "path": str(out), "bytes": size,
                      "metadata_keys": sorted(meta)}))
    return 0


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser("export", help="download a checkpoint's policy as ONNX",
                       description="Download a checkpoint's deterministic policy as an ONNX "
                       "file with its deployment metadata (metadata_props).")
    p.add_argument("checkpoint", type=int, metavar="CHECKPOINT_ID")
    p.add_argument("-o", "--output", default=None,
                   help="file to write (default policy-c<CHECKPOINT_ID>.onnx)")
    add_connection_args(p)
    p.set_defaults(func=cmd_export)
    return p
