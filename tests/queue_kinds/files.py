"""Test-only job kind: uploads a checkpoint, an artifact and (optionally) a motion file."""

from __future__ import annotations

from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field

KIND = "test_files"


class Config(BaseModel):
    model_config = ConfigDict(extra="forbid")
    motion_id: Annotated[int, Field(ge=1, le=2**31 - 1)] | None = None
    demo_id: Annotated[int, Field(ge=1, le=2**31 - 1)] | None = None
    payload: Annotated[str, Field(max_length=10_000)] = "checkpoint bytes"


def run(ctx) -> dict | None:  # type: ignore[no-untyped-def]
    cfg = Config.model_validate(ctx.config)
    out: dict = {"resume_from": ctx.latest_checkpoint()}
    ck = ctx.workdir / "policy.pt"
    ck.write_text(cfg.payload)
    out["checkpoint"] = ctx.upload_artifact(ck, "checkpoint", "policy.pt", {"iteration": 7})
    rep = ctx.workdir / "report.json"
    rep.write_text('{"ok": true}')
    out["report"] = ctx.upload_artifact(rep, "report", "report.json", {"note": "x"})
    if cfg.motion_id is not None:
        src = ctx.download(f"motions/{cfg.motion_id}/file", ctx.workdir / "in.npz")
        meta = {"report": {"copied_from": cfg.motion_id}}
        if cfg.demo_id is not None:
            meta["demo_id"] = cfg.demo_id
        out["motion"] = ctx.upload_artifact(src, "motion", "copy.npz", meta)
        out["motion_meta"] = ctx.get_json(f"motions/{cfg.motion_id}")
    out["latest"] = ctx.latest_checkpoint()
    return out
