"""Replay: a job's checkpoints; pick one, a skill and a target; roll out and watch it.

The rollout is the same simulated episode as POST /checkpoints/{id}/rollouts (run in a
background thread, never on viser's event loop); the robot replays it next to a translucent
reference ghost playing the skill's motion, with the target and the link's path. A skill with
an object replays the simulated object from the rollout's frames, and the reference object
(the motion's object channel, or the coach's placement) beside the ghost, as dim as the ghost.
An evaluation is an ``evaluate`` job whose result table is shown when it finishes; the
robustness sweep (``sweep``) and the throws (``throw``) are evaluate jobs too.
"""

from __future__ import annotations

import threading
import time
from typing import Any

import numpy as np

from app.viewer import data
from app.viewer.objects import ObjectNode, meta_object, object_shape
from app.viewer.panels.sweep import SweepSection, job_progress, queue_evaluation
from app.viewer.panels.throw import ThrowSection
from app.viewer.scene import MotionPlayer, RobotScene
from skills.train.ranking import best_by_probe, probe_rank

NONE = "(none)"
GHOST_COLOR = (120, 200, 255)
GHOST_OPACITY = 0.3
SIM_OBJECT_COLOR = (235, 120, 30)


def probe_text(ck: dict[str, Any] | None, best: bool) -> str:
    """One line on a checkpoint's deterministic probe, as training stored it."""
    if ck is None:
        return ""
    meta = ck.get("meta") or {}
    if probe_rank(meta) is None:
        return "*Not evaluated during training.*"
    parts = [f"SR **{float(meta['eval/success_rate']):.2f}**"]
    if isinstance(meta.get("eval/object_success_rate"), int | float):
        parts.append(f"object rule {float(meta['eval/object_success_rate']):.2f}")
    if isinstance(meta.get("eval/fall_rate"), int | float):
        parts.append(f"falls {100 * float(meta['eval/fall_rate']):.0f} %")
    if isinstance(meta.get("eval/target_error_m"), int | float):
        parts.append(f"{100 * float(meta['eval/target_error_m']):.1f} cm")
    tail = " · **the job's best**" if best else ""
    return f"Evaluated in training: {' · '.join(parts)}{tail}"


class ReplayPanel:
    def __init__(self, view: Any) -> None:
        self.view = view
        gui = view.client.gui
        g = view.guard
        self.job = gui.add_dropdown("Training job", options=(NONE,))
        self.checkpoint = gui.add_dropdown("Checkpoint", options=(NONE,))
        self.best = gui.add_button("Best checkpoint")
        self.ck_md = gui.add_markdown("")
        self.export = gui.add_button("Export ONNX")
        self.export_md = gui.add_markdown("")
        self.skill = gui.add_dropdown("Replay skill", options=(NONE,))
        self.target = gui.add_vector3("Target (m)", initial_value=(0.0, 0.0, 1.0), step=0.01)
        self.sample = gui.add_button("Sample target")
        self.run = gui.add_button("Run rollout")
        self.play = gui.add_button("Play rollout again")
        self.stored = gui.add_dropdown("Stored rollout", options=(NONE,))
        self.replay_stored = gui.add_button("Replay stored rollout")
        self.outcome = gui.add_markdown("")
        self.evaluate = gui.add_button("Evaluate checkpoint")
        self.episodes = gui.add_number("Episodes", initial_value=8, min=1, max=1000, step=1)
        self.eval_md = gui.add_markdown("")
        self.sweep = SweepSection(view, self)
        self.throws = ThrowSection(view, self)
        self.job.on_update(g(lambda _e: self._fill_checkpoints()))
        self.checkpoint.on_update(g(lambda _e: self._checkpoint_changed()))
        self.skill.on_update(g(lambda _e: self._skill_changed()))
        self.target.on_update(g(lambda _e: self._target_typed()))
        self.sample.on_click(g(self._sample))
        self.run.on_click(g(self._run))
        self.play.on_click(g(lambda _e: self._start_playback()))
        self.replay_stored.on_click(g(self._replay_stored))
        self.evaluate.on_click(g(self._evaluate))
        self.export.on_click(g(self._export))
        self.best.on_click(g(lambda _e: self._select_best()))
        self._jobs: dict[str, dict[str, Any]] = {}
        self._cks: dict[str, dict[str, Any]] = {}
        self._skills: dict[str, dict[str, Any]] = {}
        self._eval_job: int | None = None
        self._gizmo = None
        self._nodes: list[Any] = []
        self._robot: RobotScene | None = None
        self._ghost: RobotScene | None = None
        self._sim_object: ObjectNode | None = None  # the simulated object of the rollout
        self._ref_object: ObjectNode | None = None  # the reference object beside the ghost
        self._shapes: tuple[dict[str, Any] | None, dict[str, Any] | None] = (None, None)
        self._generation = 0  # bumped by hide(): an older playback thread stops drawing
        self._rollout: dict[str, Any] | None = None
        self._rollout_skill: dict[str, Any] | None = None  # the skill of the shown rollout
        self._stored: dict[str, dict[str, Any]] = {}
        self._syncing = False
        self._rng = np.random.default_rng(1)
        self.last_rollout: dict[str, Any] | None = None
        self.last_export: tuple[str, int] | None = None  # (file name, bytes) sent last
        self.played_frames = 0

    # --- lists -------------------------------------------------------------------------------

    def on_snapshot(self, snap: Any) -> None:
        cur_job, cur_skill = self.job.value, self.skill.value
        self._jobs = {f"#{j['id']} {j['status']}": j for j in snap.jobs if j["kind"] == "train"}
        self.job.options = tuple(self._jobs) or (NONE,)
        for lbl, j in self._jobs.items():
            if cur_job.split(" ")[0] == f"#{j['id']}":
                self.job.value = lbl
        self._skills = {f"#{d['id']} {d['name']}": d for d in snap.skills}
        self.skill.options = tuple(self._skills) or (NONE,)
        if cur_skill in self._skills:
            self.skill.value = cur_skill
        self._fill_checkpoints()
        self._show_evaluation(snap)
        self.sweep.on_snapshot(snap)
        self.throws.on_snapshot(snap)

    def _checkpoint_changed(self) -> None:
        self._show_probe()
        self._fill_stored()
        self.sweep.on_snapshot(self.view.studio.snapshot)
        self.throws.on_snapshot(self.view.studio.snapshot)

    def _fill_checkpoints(self) -> None:
        j = self._jobs.get(self.job.value)
        cks = self.view.studio.snapshot.checkpoints.get(j["id"], []) if j else []
        cur = self.checkpoint.value
        self._cks = {f"#{c['id']} iteration {c['iteration']}": c for c in cks}
        self.checkpoint.options = tuple(self._cks) or (NONE,)
        if cur in self._cks:
            self.checkpoint.value = cur
        self._show_probe()
        self._fill_stored()

    def best_label(self) -> str | None:
        """The dropdown label of the job's checkpoint with the best probe (the rule of
        GET /jobs/{id}/checkpoints/best), None where none was evaluated."""
        return best_by_probe((c.get("meta"), int(c["iteration"]), lbl)
                             for lbl, c in self._cks.items())

    def _select_best(self) -> None:
        lbl = self.best_label()
        if lbl is None:
            raise ValueError("no checkpoint of this job has been evaluated yet: the probe runs "
                             "every eval_interval iterations of training")
        self.checkpoint.value = lbl  # a change runs _checkpoint_changed (viser's callback)
        self._show_probe()  # unchanged: the callback does not run, the text is still due

    def _show_probe(self) -> None:
        """The selected checkpoint's probe figures, and whether it is the job's best: a
        policy's quality swings while PPO goes on, so the last checkpoint need not be it."""
        ck = self.current_checkpoint()
        self.ck_md.content = probe_text(ck, ck is not None
                                        and self.checkpoint.value == self.best_label())

    def _fill_stored(self) -> None:
        """The selected checkpoint's stored rollouts (anyone's), newest first: what a viewer
        replays, since only a coach may simulate a new one."""
        ck = self.current_checkpoint()
        rows = self.view.studio.snapshot.rollouts.get(ck["id"], []) if ck else []
        cur = self.stored.value
        self._stored = {self._stored_label(r): r for r in rows}
        self.stored.options = tuple(self._stored) or (NONE,)
        if cur in self._stored:
            self.stored.value = cur

    def _skill_by_id(self, skill_id: Any) -> dict[str, Any] | None:
        return next((d for d in self._skills.values() if d["id"] == skill_id), None)

    def _stored_label(self, r: dict[str, Any]) -> str:
        sk = self._skill_by_id(r.get("skill_id"))
        out = r.get("outcome") or {}
        name = sk["name"] if sk else f"skill {r.get('skill_id')}"
        parts = [f"#{r['id']} {name}",
                 "success" if out.get("success") else "miss"]
        if out.get("error_m") is not None:
            parts.append(f"{float(out['error_m']):.3f} m")
        return " · ".join(parts)

    def current_checkpoint(self) -> dict[str, Any] | None:
        return self._cks.get(self.checkpoint.value)

    def selected_checkpoint(self) -> dict[str, Any]:
        ck = self.current_checkpoint()
        if ck is None:
            raise ValueError("choose a training job and one of its checkpoints first")
        return ck

    def _need(self) -> tuple[dict[str, Any], dict[str, Any]]:
        ck = self.selected_checkpoint()
        sk = self._skills.get(self.skill.value)
        if sk is None:
            raise ValueError("choose the skill to replay")
        return ck, sk

    # --- target ------------------------------------------------------------------------------

    def _skill_changed(self) -> None:
        sk = self._skills.get(self.skill.value)
        if sk and sk.get("nominal"):
            self._set_target(np.asarray(sk["nominal"]["position"], dtype=np.float64))

    def _set_target(self, pos: np.ndarray) -> None:
        v = self.view
        self._syncing = True
        try:
            self.target.value = tuple(float(x) for x in np.round(pos, 3))
        finally:
            self._syncing = False
        if self._gizmo is None:
            self._gizmo = v.client.scene.add_transform_controls(
                "/replay/target_gizmo", scale=0.2, disable_rotations=True, position=pos)
            self._gizmo.on_update(v.guard(self._gizmo_moved))
        else:
            self._gizmo.position = pos

    def _gizmo_moved(self, _h: Any) -> None:
        self._syncing = True
        try:
            self.target.value = tuple(float(x) for x in np.round(self._gizmo.position, 3))
        finally:
            self._syncing = False

    def _target_typed(self) -> None:
        if not self._syncing and self._gizmo is not None:
            self._gizmo.position = np.asarray(self.target.value, dtype=np.float64)

    def _sample(self, _e: Any) -> None:
        from skills.skill import Skill

        sk = self._skills.get(self.skill.value)
        if sk is None:
            raise ValueError("choose the skill to replay")
        targets = Skill.from_dict(sk).sample_goals(1, self._rng)
        self._set_target(targets.position[0])

    # --- export ------------------------------------------------------------------------------

    def _export(self, _e: Any) -> None:
        """The selected checkpoint as ONNX, offered to the browser: a read (every role), as
        GET /checkpoints/{id}/onnx, exported once and then served from its stored artifact."""
        ck = self.selected_checkpoint()
        self.export_md.content = f"Exporting checkpoint #{ck['id']} to ONNX..."
        threading.Thread(target=self.view.guard(self._export_thread), args=(ck["id"],),
                         daemon=True).start()

    def _export_thread(self, checkpoint_id: int) -> None:
        from app.services.checkpoints import onnx_export
        from storage.blobs import BlobStore

        v = self.view
        blobs = BlobStore(v.studio.settings.blob_dir)
        sha, name = onnx_export(v.studio.session, blobs, checkpoint_id)
        content = blobs.path(sha).read_bytes()
        v.client.send_file_download(name, content, save_immediately=True)
        self.last_export = (name, len(content))
        self.export_md.content = (f"Exported checkpoint #{checkpoint_id}: {name} "
                                  f"({len(content) / 1024:.0f} KiB), sent to the browser")

    # --- rollout -----------------------------------------------------------------------------

    def _run(self, _e: Any) -> None:
        self.view.authorize("running a rollout")
        ck, sk = self._need()
        target = [float(x) for x in self.target.value]
        self.outcome.content = f"Rolling out checkpoint #{ck['id']} on {sk['name']}..."
        threading.Thread(target=self.view.guard(self._rollout_thread),
                         args=(ck["id"], sk, target), daemon=True).start()

    def _rollout_thread(self, checkpoint_id: int, skill: dict[str, Any], target: list[float]
                        ) -> None:
        v = self.view
        rollout = data.run_rollout(v.studio.session, v.studio.settings, checkpoint_id,
                                   skill["id"], target)
        self._rollout = rollout
        self._rollout_skill = skill
        self.last_rollout = rollout
        self.outcome.content = (f"Rollout of checkpoint #{checkpoint_id} on "
                                f"{skill['name']}: " + outcome_text(rollout))
        self._start_playback(skill)

    def _replay_stored(self, _e: Any) -> None:
        """Replay a stored rollout as it was recorded: a read, so open to every role."""
        r = self._stored.get(self.stored.value)
        if r is None:
            raise ValueError("choose a checkpoint and one of its stored rollouts")
        v = self.view
        with v.studio.session() as s:
            rollout = data.stored_rollout(s, v.studio.settings, r["id"])
        skill = self._skill_by_id(rollout["skill_id"])
        if skill is None and not rollout.get("robot"):
            raise ValueError(f"rollout #{r['id']}: its skill {rollout['skill_id']} was deleted "
                             "and the rollout does not name its robot")
        self._rollout = rollout
        self._rollout_skill = skill
        self.last_rollout = rollout
        self.outcome.content = (f"Replaying stored rollout #{r['id']} of checkpoint "
                                f"#{rollout['checkpoint_id']} on {rollout.get('skill')}: "
                                + outcome_text(rollout))
        self._start_playback(skill)

    def _start_playback(self, skill: dict[str, Any] | None = None) -> None:
        r = self._rollout
        if r is None:
            raise ValueError("run a rollout first")
        v = self.view
        skill = skill or self._rollout_skill
        assets = v.studio.robot(r.get("robot") or skill["robot"])
        player = MotionPlayer(assets.model, np.asarray(r["root_pos"]), np.asarray(r["root_quat"]),
                              np.asarray(r["joint_pos"]), r["joint_names"],
                              fps=float(r.get("fps") or 50.0))
        ghost_player = None
        motion = None
        if skill is not None:
            with v.studio.session() as s:
                motion = data.load_motion(s, skill["motion_id"])
            ghost_player = MotionPlayer.from_motion(assets.model, motion)
        obj = r.get("object") or (skill or {}).get("object")
        scene = v.client.scene
        v.playing = False
        with v.client.atomic():
            self.hide()
            v.show_editing(False)
            v.frame_camera(r["root_pos"])
            self._robot = RobotScene(scene, v.client.atomic, assets.model, name="/replay/robot",
                                     geoms=assets.geoms)
            self._ghost = RobotScene(scene, v.client.atomic, assets.model, name="/replay/ghost",
                                     geoms=assets.geoms, color=GHOST_COLOR, opacity=GHOST_OPACITY)
            self._add_objects(scene, obj, r, motion)
            tgt = np.asarray(r.get("target_position") or self.target.value, dtype=np.float64)
            self._nodes.append(scene.add_icosphere("/replay/target", radius=0.04,
                                                   color=(230, 30, 30), position=tgt))
            path = np.asarray(r.get("link_path") or [], dtype=np.float32)
            if path.ndim == 2 and len(path) >= 2:
                seg = np.stack([path[:-1], path[1:]], axis=1)
                self._nodes.append(scene.add_line_segments("/replay/link_path", seg,
                                                           (255, 140, 0), thickness=0.01))
        fps = float(r.get("fps") or 50.0)
        times = np.asarray(r.get("t") or np.arange(player.num_frames) / fps, dtype=np.float64)
        threading.Thread(target=v.guard(self._play),
                         args=(player, ghost_player, fps, times, r, obj, motion,
                               self._generation), daemon=True).start()

    def _add_objects(self, scene: Any, obj: dict[str, Any] | None, r: dict[str, Any],
                     motion: Any) -> None:
        """The simulated object (from the rollout's frames) and, if the reference has one,
        the reference object next to the ghost."""
        shape = object_shape(obj)
        if shape is not None and r.get("object_pos"):
            self._sim_object = ObjectNode(scene, "/replay/object", SIM_OBJECT_COLOR)
        ref_shape = object_shape(obj, meta_object(motion) if motion is not None else None)
        placed = (obj or {}).get("position")
        if ref_shape is not None and motion is not None and (motion.has_object or placed):
            self._ref_object = ObjectNode(scene, "/replay/ghost_object", GHOST_COLOR,
                                          opacity=GHOST_OPACITY)
        self._shapes = (shape, ref_shape)

    def _show_objects(self, t: int, r: dict[str, Any], obj: dict[str, Any] | None,
                      motion: Any, ref_frame: int) -> None:
        shape, ref_shape = self._shapes
        sim, ref = self._sim_object, self._ref_object
        if sim is not None:
            sim.show(shape, r["object_pos"][t], r["object_quat"][t])
        if ref is not None and motion is not None:
            if motion.has_object:
                k = int(np.clip(ref_frame, 0, motion.num_frames - 1))
                quat = None if motion.object_quat is None else motion.object_quat[k]
                ref.show(ref_shape, motion.object_pos[k], quat)
            else:
                ref.show(ref_shape, (obj or {})["position"])

    def _play(self, player: MotionPlayer, ghost: MotionPlayer | None, fps: float,
              times: np.ndarray, r: dict[str, Any] | None = None,
              obj: dict[str, Any] | None = None, motion: Any = None,
              generation: int | None = None) -> None:
        """Replay at the policy rate; the ghost (and the reference object) shows the reference
        at the same motion time, the simulated object moves with the robot. Stops when the
        replay is hidden or replaced (``generation``)."""
        for t in range(player.num_frames):
            if self.view.closed.is_set():
                return
            if generation is not None and generation != self._generation:
                return
            player.show(self._robot, t)
            ref_frame = int(round(times[t] * ghost.fps)) if ghost is not None else t
            if ghost is not None:
                ghost.show(self._ghost, ref_frame)
            if r is not None:
                with self.view.client.atomic():
                    self._show_objects(t, r, obj, motion, ref_frame)
            time.sleep(1.0 / fps)
        self.played_frames = player.num_frames

    def hide(self) -> None:
        """Back to editing: remove the replayed robot, its ghost, target and path (and a
        replayed throw)."""
        self.throws.hide()
        self._generation += 1
        for node in self._nodes:
            node.remove()
        self._nodes = []
        for robot in (self._robot, self._ghost):
            if robot is not None:
                robot.remove()
        self._robot = self._ghost = None
        for node in (self._sim_object, self._ref_object):
            if node is not None:
                node.remove()
        self._sim_object = self._ref_object = None

    # --- evaluation --------------------------------------------------------------------------

    def _evaluate(self, _e: Any) -> None:
        self.view.authorize("evaluating a checkpoint")
        ck, sk = self._need()
        body = {"skill_ids": [sk["id"]], "episodes": int(self.episodes.value),
                "num_envs": min(8, int(self.episodes.value))}
        self._eval_job = queue_evaluation(self.view, ck["id"], body, "Evaluation queued")

    def _show_evaluation(self, snap: Any) -> None:
        if self._eval_job is None:
            return
        job = next((j for j in snap.jobs if j["id"] == self._eval_job), None)
        if job is None:
            return
        if job["status"] != "succeeded":
            self.eval_md.content = job_progress("Evaluation", job)
            return
        self.eval_md.content = evaluation_table(job.get("result") or {})


def outcome_text(rollout: dict[str, Any]) -> str:
    """A rollout's outcome in one line: success, contact error, approach, imitation, object."""
    out = rollout.get("outcome") or {}
    parts = [f"**{'success' if out.get('success') else 'miss'}**"]
    for key, name in (("error_m", "contact error"), ("min_dist_m", "closest approach"),
                      ("imitation_error_m", "imitation error")):
        if out.get(key) is not None:
            parts.append(f"{name} {float(out[key]):.3f} m")
    if rollout.get("contact_time_s") is not None:
        parts.append(f"contact at {float(rollout['contact_time_s']):.2f} s")
    parts += object_outcome(rollout)
    if out.get("fallen"):
        parts.append("fell")
    return " · ".join(parts)


def object_outcome(rollout: dict[str, Any]) -> list[str]:
    """The rollout's object results in the coach's words: its rule, the object's error."""
    out = rollout.get("outcome") or {}
    obj = rollout.get("object") or {}
    parts = []
    rule = obj.get("success", "none")
    value = out.get("rule_success")
    if rule != "none" and value is not None:
        if isinstance(value, bool):
            parts.append(f"{rule} rule {'met' if value else 'missed'}")
        else:
            parts.append(f"{rule} rule {float(value):.2f}")
    if out.get("object_error_m") is not None:
        parts.append(f"{obj.get('kind', 'object')} error {float(out['object_error_m']):.3f} m")
    return parts


EVAL_COLUMNS = (("sr", "SR"), ("gsr", "GSR"), ("target_error_mean_m", "target error (m)"),
                ("target_error_p90_m", "p90 error (m)"), ("fall_rate", "falls"),
                ("imitation_error_m", "imitation error (m)"))


def _cell(value: Any) -> str:
    return "-" if value is None else f"{float(value):.3f}"


def evaluation_table(result: dict[str, Any]) -> str:
    """A markdown table of an evaluation report (skills/evaluate.py): one row per skill."""
    head = "| skill | " + " | ".join(name for _k, name in EVAL_COLUMNS) + " |"
    lines = [head, "|---" * (len(EVAL_COLUMNS) + 1) + "|"]
    for r in result.get("skills") or []:
        lines.append(f"| {r.get('name', r.get('skill_id'))} | "
                     + " | ".join(_cell(r.get(k)) for k, _n in EVAL_COLUMNS) + " |")
    lines.append("| **all** | " + " | ".join(_cell(result.get(k)) for k, _n in EVAL_COLUMNS)
                 + " |")
    return "\n".join(lines)
