"""Worker side of the ``train`` job: fetch the skills and motions, train, stream metrics.

Every iteration's metrics (each reward term, episode length, success rate, target error,
env-steps/s, PPO losses) go to the server; checkpoints are uploaded at the configured
interval and at the end, and with them the run's TensorBoard event files (kind
``tensorboard``; a later upload of a file supersedes the earlier). Cancellation is checked
after every iteration. A requeued job resumes from its latest checkpoint and continues the
iteration count. A job with ``init_checkpoint_id`` downloads that checkpoint (of any job) and
starts from its weights (skills.train.grow), at iteration 0. A ``gpus: N`` job trains on N
rank processes, one per GPU (skills.train.distributed); rank 0 feeds this process, which
alone talks to the server, and a failed rank fails the job with its error.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

KIND = "train"
TB_KIND = "tensorboard"
# what a checkpoint's meta and the job's final result carry: training and evaluation figures
SUMMARY_METRICS = ("success_rate", "target_error_m", "reward/total", "episode_return",
                   "eval/success_rate", "eval/target_error_m", "eval/fall_rate",
                   "eval/object_success_rate")


def _fetch(ctx, skill_ids: list[int]) -> tuple[list, list]:
    from skills.motion import Motion, MotionError
    from skills.skill import Skill
    from worker.context import JobFailed

    skills, motions = [], []
    for sid in skill_ids:
        data = ctx.get_json(f"skills/{sid}")
        try:
            skill = Skill.from_dict(data)
        except ValueError as exc:
            raise JobFailed(f"skill {sid} is not usable: {exc}") from exc
        if skill.nominal is None:
            raise JobFailed(f"skill {sid} has no nominal interaction")
        path = ctx.download(f"motions/{skill.motion_id}/file",
                            ctx.workdir / f"motion_{skill.motion_id}.npz")
        try:
            motions.append(Motion.load(path))
        except MotionError as exc:
            raise JobFailed(f"motion {skill.motion_id} of skill {sid}: {exc}") from exc
        skills.append(skill)
    return skills, motions


def upload_logs(ctx, iteration: int, sent: dict[str, int]) -> int:
    """Upload the run's TensorBoard event files (kind ``tensorboard``) that grew since they
    were last sent (``sent``: name -> size, updated); returns how many went up."""
    from skills.train.job import TB_DIR

    folder = Path(ctx.workdir) / TB_DIR
    files = sorted(p for p in folder.glob("events.out.tfevents.*") if p.is_file()) \
        if folder.is_dir() else []
    count = 0
    for path in files:
        size = path.stat().st_size
        if sent.get(path.name) == size:
            continue
        ctx.upload_artifact(path, TB_KIND, path.name, meta={"iteration": iteration})
        sent[path.name] = size
        count += 1
    return count


def _download_init(ctx, checkpoint_id: int) -> Path:
    """The checkpoint a new job starts from (``init_checkpoint_id``), of any job."""
    from worker.context import JobFailed, ServerError

    try:
        return ctx.download(f"checkpoints/{checkpoint_id}/file",
                            ctx.workdir / f"init_{checkpoint_id}.pt")
    except ServerError as exc:
        if exc.status == 404:
            raise JobFailed(f"init_checkpoint_id: checkpoint {checkpoint_id} does not exist "
                            "(deleted since the job was queued?)") from exc
        raise


def init_message(info: dict[str, Any]) -> str:
    """One line for the job's progress: where the weights came from and what was grown."""
    msg = (f"started from checkpoint {info.get('init_checkpoint_id')} (iteration "
           f"{info.get('init_checkpoint_iteration')})")
    if info.get("grown"):
        added = ", ".join(f"{s['id']} ({s['name']!r})" for s in info["skills_added"])
        msg += f"; skill inputs grown for {added}"
    return msg + f"; optimizer state {info.get('optimizer')}"


def run(ctx) -> dict[str, Any]:
    from skills.robots import RobotError
    from skills.train.job import run_training
    from worker.context import JobFailed

    cfg = ctx.config
    total = int(cfg["iterations"])
    gpus = int(cfg.get("gpus", 1))
    if cfg.get("device") == "cuda":
        import torch

        if not torch.cuda.is_available():
            raise JobFailed("device 'cuda' was requested but this worker has no CUDA GPU")
        if gpus > torch.cuda.device_count():
            raise JobFailed(f"gpus: {gpus} were requested but this worker has "
                            f"{torch.cuda.device_count()} CUDA GPU(s)")
    skills, motions = _fetch(ctx, list(ctx.skill_ids))
    resume = init = None
    latest = ctx.latest_checkpoint()
    if latest:
        resume = ctx.download(f"checkpoints/{latest['id']}/file",
                              ctx.workdir / f"resume_{latest['id']}.pt")
    elif cfg.get("init_checkpoint_id") is not None:
        init = _download_init(ctx, int(cfg["init_checkpoint_id"]))

    def on_init(info: dict[str, Any]) -> None:
        ctx.progress(0.0, init_message(info))
        ctx.flush_progress()

    probed: dict[str, float] = {}

    def on_iteration(it: int, metrics: dict[str, float]) -> bool:
        ctx.log_metrics(it, {k: v for k, v in metrics.items() if math.isfinite(v)})
        sr = metrics.get("success_rate")
        msg = f"iteration {it}/{total}" + (f", training SR {sr:.2f}" if sr is not None else "")
        probed.update({k: v for k, v in metrics.items() if k == "eval/success_rate"})
        if probed:  # the latest deterministic probe's figure (every eval_interval iterations)
            msg += f", evaluation SR {probed['eval/success_rate']:.2f}"
        ctx.progress(it / total, msg)
        ctx.flush_progress()  # also fetches the cancel flag
        return not ctx.cancelled()

    sent: dict[str, int] = {}  # event files uploaded: name -> size

    def on_checkpoint(path: Path, it: int, metrics: dict[str, float]) -> None:
        meta = {"iteration": it, "robot": cfg["robot"], "skill_ids": list(ctx.skill_ids)}
        for k in SUMMARY_METRICS:
            if k in metrics and math.isfinite(metrics[k]):
                meta[k] = metrics[k]
        ctx.upload_artifact(path, "checkpoint", path.name, meta=meta)
        upload_logs(ctx, it, sent)

    from skills.train.distributed import RankFailed, run_distributed

    train = run_distributed if gpus > 1 else run_training  # one process per GPU
    try:
        result = train(skills, motions, cfg, ctx.workdir, on_iteration, on_checkpoint,
                       resume_from=resume, init_from=init, on_init=on_init)
    except (RobotError, ValueError, RankFailed) as exc:
        raise JobFailed(str(exc)) from exc
    upload_logs(ctx, result["iterations"], sent)  # the writer is closed: the files are complete
    final = {k: v for k, v in result.pop("final_metrics").items() if math.isfinite(v)}
    result["final"] = {k: final[k] for k in (*SUMMARY_METRICS, "episode_length_s",
                                             "env_steps_per_s") if k in final}
    return result
