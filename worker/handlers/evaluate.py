"""Worker side of the ``evaluate`` job: download the checkpoint and motions, run the episodes.

The report (skills/evaluate.py) is the job's result and is uploaded as a ``report`` artifact
(evaluation.json); a sweep uploads sweep.json and sweep.csv, throws (skills/throws/)
throws.json. Progress moves per skill and region; cancel stops between episodes.
"""

from __future__ import annotations

import json
from typing import Any

KIND = "evaluate"


def run(ctx) -> dict[str, Any] | None:  # type: ignore[no-untyped-def]
    from skills.evaluate import evaluate, policy_env
    from skills.motion import Motion, MotionError
    from skills.train.checkpoint import CheckpointError
    from worker.context import JobFailed

    cfg = ctx.config
    cid = int(cfg["checkpoint_id"])
    ctx.progress(0.0, f"downloading checkpoint {cid}")
    path = ctx.download(f"checkpoints/{cid}/file", ctx.workdir / f"checkpoint_{cid}.pt")
    cache: dict[int, Motion] = {}

    def motion_of(motion_id: int) -> Motion:
        if motion_id not in cache:
            dest = ctx.download(f"motions/{motion_id}/file", ctx.workdir / f"m{motion_id}.npz")
            cache[motion_id] = Motion.load(dest)
        return cache[motion_id]

    if cfg.get("mode") == "sweep":
        return _sweep(ctx, path, motion_of)
    if cfg.get("mode") == "throws":
        return _throws(ctx, path, motion_of)
    try:
        env, policy, skills = policy_env(path, motion_of, num_envs=int(cfg.get("num_envs", 32)),
                                         randomize=bool(cfg.get("randomize", False)),
                                         seed=int(cfg.get("seed", 0)))
    except (CheckpointError, MotionError, ValueError) as exc:
        raise JobFailed(f"cannot evaluate checkpoint {cid}: {exc}") from exc
    try:
        ids = [s.id for s in skills]
        if ctx.skill_ids:
            missing = [s for s in ctx.skill_ids if s not in ids]
            if missing:
                raise JobFailed(f"checkpoint {cid} was not trained on skills {missing}")
            indices = [ids.index(s) for s in ctx.skill_ids]
        else:
            indices = list(range(len(skills)))
        ecfg = _eval_config(cfg)
        try:
            report = evaluate(env, policy, skills, ecfg, progress=ctx.progress,
                              cancelled=ctx.cancelled, indices=indices)
        except InterruptedError:
            return {"cancelled": True}
    finally:
        env.close()
    report["checkpoint_id"] = cid
    report["iteration"] = getattr(policy, "meta", {}).get("iteration")
    out = ctx.workdir / "evaluation.json"
    out.write_text(json.dumps(report))
    ctx.upload_artifact(out, "report", "evaluation.json",
                        meta={"checkpoint_id": cid, "sr": report["sr"], "gsr": report["gsr"],
                              "target_error_mean_m": report["target_error_mean_m"]})
    ctx.progress(1.0, f"SR {report['sr']:.2f}, GSR {report['gsr']:.2f}")
    return report


def _eval_config(cfg: dict[str, Any]):  # type: ignore[no-untyped-def]
    from skills.evaluate import EvalConfig

    return EvalConfig(episodes=int(cfg.get("episodes", 32)),
                      tolerance_m=float(cfg.get("tolerance_m", 0.1)),
                      widen=float(cfg.get("widen", 2.0)), lead_s=float(cfg.get("lead_s", 1.0)),
                      num_envs=int(cfg.get("num_envs", 32)), seed=int(cfg.get("seed", 0)),
                      randomize=bool(cfg.get("randomize", False)))


def _indices(ctx, path, cid: int) -> list[int] | None:  # type: ignore[no-untyped-def]
    """The checkpoint's skill indices of the job's skill ids (None: all)."""
    from skills.train.checkpoint import CheckpointError, load_policy
    from worker.context import JobFailed

    if not ctx.skill_ids:
        return None
    try:
        policy, _ = load_policy(path)
    except CheckpointError as exc:
        raise JobFailed(f"cannot evaluate checkpoint {cid}: {exc}") from exc
    ids = [d.get("id") for d in getattr(policy, "meta", {}).get("skills", [])]
    missing = [s for s in ctx.skill_ids if s not in ids]
    if missing:
        raise JobFailed(f"checkpoint {cid} was not trained on skills {missing}")
    return [ids.index(s) for s in ctx.skill_ids]


def _throws(ctx, path, motion_of) -> dict[str, Any] | None:  # type: ignore[no-untyped-def]
    """Throws mode: the summary and outcomes as the result, throws.json (with the first
    throw's replay) as the artifact."""
    from skills.motion import MotionError
    from skills.throws import ThrowConfig, evaluate_throws
    from skills.train.checkpoint import CheckpointError
    from worker.context import JobFailed

    cfg = ctx.config
    cid = int(cfg["checkpoint_id"])
    tcfg = ThrowConfig.from_dict(cfg.get("throws") or {})
    tcfg.num_envs = min(int(cfg.get("num_envs", 16)), tcfg.throws)
    tcfg.seed = int(cfg.get("seed", tcfg.seed))
    indices = _indices(ctx, path, cid)
    try:
        result = evaluate_throws(path, motion_of, tcfg, record=1, indices=indices,
                                 progress=ctx.progress, cancelled=ctx.cancelled)
    except InterruptedError:
        return {"cancelled": True}
    except (CheckpointError, MotionError, ValueError) as exc:
        raise JobFailed(f"cannot throw at checkpoint {cid}: {exc}") from exc
    result["checkpoint_id"] = cid
    out = ctx.workdir / "throws.json"
    out.write_text(json.dumps(result))
    ctx.upload_artifact(out, "report", "throws.json",
                        meta={"checkpoint_id": cid, "hit_rate": result["hit_rate"]})
    for o in result["outcomes"]:  # the replay stays in the artifact
        o.pop("replay", None)
    ctx.progress(1.0, f"hit rate {result['hit_rate']:.2f} over {result['throws']} throws")
    return result


def _sweep(ctx, path, motion_of) -> dict[str, Any] | None:  # type: ignore[no-untyped-def]
    """Sweep mode: the robustness table as the result, sweep.json and sweep.csv artifacts."""
    from skills.evaluate import SWEEP_FACTORS, sweep, sweep_csv
    from skills.motion import MotionError
    from skills.train.checkpoint import CheckpointError
    from worker.context import JobFailed

    cfg = ctx.config
    cid = int(cfg["checkpoint_id"])
    factors = {k: tuple(v) for k, v in (cfg.get("sweep") or SWEEP_FACTORS).items()}
    indices = _indices(ctx, path, cid)
    try:
        result = sweep(path, motion_of, _eval_config(cfg), factors, indices,
                       progress=ctx.progress, cancelled=ctx.cancelled)
    except InterruptedError:
        return {"cancelled": True}
    except (CheckpointError, MotionError, ValueError) as exc:
        raise JobFailed(f"cannot sweep checkpoint {cid}: {exc}") from exc
    result["checkpoint_id"] = cid
    out = ctx.workdir / "sweep.json"
    out.write_text(json.dumps(result))
    ctx.upload_artifact(out, "report", "sweep.json", meta={"checkpoint_id": cid})
    table = ctx.workdir / "sweep.csv"
    table.write_text(sweep_csv(result))
    ctx.upload_artifact(table, "report", "sweep.csv", meta={"checkpoint_id": cid})
    ctx.progress(1.0, f"sweep of {len(result['rows'])} rows done")
    return result
