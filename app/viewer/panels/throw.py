"""Replay > Throw: balls thrown at the selected checkpoint's library, watched in 3D.

"Throw" enqueues the ``evaluate`` job in throws mode through the same service as
POST /checkpoints/{id}/evaluate (``{"mode": "throws", "throws": {...}}``, see
``skills.throws``): the planner tracks the ball from a simulated tracker, predicts its path,
picks the skill and its timing, and the policy plays it. When the job is done the panel shows
the hit rate and the misses by reason, and replays the first throw from its throws.json
artifact: the tracker's fixes, the filter's estimate and predicted path (with its bounces) at
the lock, each skill's contact point, the chosen skill, the lock, the contact and the outcome,
then the robot and the ball moving.
"""

from __future__ import annotations

import json
import threading
import time
from typing import Any

import numpy as np

from app.viewer import data
from app.viewer.objects import ObjectNode
from app.viewer.panels.sweep import job_progress, newest_evaluation, queue_evaluation
from app.viewer.scene import MotionPlayer, RobotScene

FIX_COLOR = (40, 160, 255)
PATH_COLOR = (255, 200, 0)
CONTACT_COLOR = (60, 200, 80)
SKILL_COLOR = (200, 60, 200)
BALL_COLOR = (220, 230, 60)
MAX_THROW_ENVS = 8


AIMS = {"at the goal regions": "region", "by direction": "launcher"}


def _range(v: Any) -> list[float]:
    return [float(v[0]), float(v[1])]


def throws_body(count: int, speed: Any, distance: Any, bounce: bool, noise_mm: float,
                latency_ms: float, rate_hz: float, aim: str = "region",
                elevation_deg: Any = (0.0, 20.0), azimuth_deg: Any = (-5.0, 5.0)
                ) -> dict[str, Any]:
    """The evaluate body of the Throw fields (checked by the job kind: a bad range is a 422
    that names it). ``aim`` "region" aims each ball into a skill's goal region; "launcher"
    throws it by elevation and azimuth (0: straight at the robot)."""
    return {"mode": "throws", "num_envs": max(1, min(MAX_THROW_ENVS, int(count))),
            "throws": {"throws": int(count), "speed": _range(speed),
                       "distance": _range(distance), "bounce": bool(bounce), "aim": aim,
                       "elevation_deg": _range(elevation_deg),
                       "azimuth_deg": _range(azimuth_deg),
                       "tracker": {"noise_m": float(noise_mm) / 1000.0,
                                   "latency_s": float(latency_ms) / 1000.0,
                                   "rate_hz": float(rate_hz)}}}


def throw_summary(result: dict[str, Any]) -> str:
    """Hit rate, chosen skills and misses in the coach's words (markdown)."""
    misses = ", ".join(f"{k} {v}" for k, v in (result.get("misses") or {}).items() if v)
    chosen = ", ".join(f"{k} {v}" for k, v in (result.get("chosen") or {}).items() if v)
    err = result.get("contact_error_mean_m")
    lines = [f"**Hit rate {float(result.get('hit_rate', 0)):.2f}** over "
             f"{result.get('throws', 0)} throw(s)"
             + ("" if err is None else f" · contact error {100 * float(err):.1f} cm"),
             f"Chosen: {chosen or '-'}", f"Misses: {misses or 'none'}"]
    return "  \n".join(lines)


def throw_outcome(outcome: dict[str, Any]) -> str:
    """One throw: the chosen skill, the lock, the contact or why it missed."""
    parts = [f"{float(outcome['speed']):.1f} m/s"]
    if outcome.get("skill"):
        parts.append(f"chose **{outcome['skill']}**, locked at {float(outcome['lock_t']):.2f} s")
    if outcome.get("hit"):
        parts.append(f"**hit** at {float(outcome['contact_t']):.2f} s, "
                     f"{100 * float(outcome['contact_error_m']):.1f} cm off the contact point")
    else:
        parts.append(f"**miss: {outcome.get('miss_reason')}**")
    return "First throw: " + " · ".join(parts)


def robot_frames(frames: list[dict[str, Any]]) -> tuple[np.ndarray, ...] | None:
    """Root positions, orientations and joint angles for every replay frame: before the lock
    the robot waits in the pose of its first frame in play; None if it never played."""
    played = [f for f in frames if f.get("locked")]
    if not played:
        return None
    first = played[0]
    rows = [f if f.get("locked") else first for f in frames]
    return (np.array([f["root_pos"] for f in rows]), np.array([f["root_quat"] for f in rows]),
            np.array([f["joint_pos"] for f in rows]))


class ThrowSection:
    """The Throw folder under the Replay panel."""

    def __init__(self, view: Any, replay: Any) -> None:
        self.view = view
        self.replay = replay
        gui = view.client.gui
        g = view.guard
        self.folder = gui.add_folder("Throw")
        with self.folder:
            self.count = gui.add_number("Throws", initial_value=1, min=1, max=500, step=1)
            self.speed = gui.add_vector2("Speed (m/s)", initial_value=(4.0, 5.0), step=0.1)
            self.distance = gui.add_vector2("Distance (m)", initial_value=(1.5, 3.0), step=0.1)
            self.aim = gui.add_dropdown("Aim", options=tuple(AIMS))
            self.elevation = gui.add_vector2("Elevation (deg)", initial_value=(0.0, 20.0),
                                             step=1.0)
            self.azimuth = gui.add_vector2("Azimuth (deg)", initial_value=(-5.0, 5.0), step=1.0)
            self.bounce = gui.add_checkbox("Bounce on the way", initial_value=False)
            self.noise = gui.add_number("Tracker noise (mm)", initial_value=3.0, min=0.0,
                                        max=100.0, step=0.5)
            self.latency = gui.add_number("Tracker latency (ms)", initial_value=10.0, min=0.0,
                                          max=500.0, step=1.0)
            self.rate = gui.add_number("Tracker rate (Hz)", initial_value=240.0, min=10.0,
                                       max=2000.0, step=10.0)
            self.throw = gui.add_button("Throw")
            self.status = gui.add_markdown("Throws balls at the selected checkpoint's library.")
            self.summary = gui.add_markdown("")
            self.first = gui.add_markdown("")
            self.again = gui.add_button("Replay the throw", visible=False)
        self.throw.on_click(g(self._throw))
        self.again.on_click(g(lambda _e: self._play_report()))
        self.job_id: int | None = None
        self._shown: int | None = None
        self._report: dict[str, Any] | None = None
        self._nodes: list[Any] = []
        self._robot: RobotScene | None = None
        self._ball: ObjectNode | None = None
        self._generation = 0
        self.played_frames = 0

    def config(self) -> dict[str, Any]:
        return throws_body(int(self.count.value), self.speed.value, self.distance.value,
                           bool(self.bounce.value), float(self.noise.value),
                           float(self.latency.value), float(self.rate.value),
                           AIMS[self.aim.value], self.elevation.value, self.azimuth.value)

    def _throw(self, _e: Any) -> None:
        self.view.authorize("throwing at a checkpoint")
        ck = self.replay.selected_checkpoint()
        body = {"skill_ids": [], **self.config()}
        self.job_id = queue_evaluation(self.view, ck["id"], body, "Throw queued")
        self.status.content = f"Throw job #{self.job_id}: queued"

    def _job(self, snap: Any) -> dict[str, Any] | None:
        ck = self.replay.current_checkpoint()
        return None if ck is None else newest_evaluation(snap, ck["id"], "throws", self.job_id)

    def on_snapshot(self, snap: Any) -> None:
        job = self._job(snap)
        if job is None:
            return
        if job["status"] != "succeeded":
            self.status.content = job_progress("Throw", job)
            return
        if self._shown == job["id"]:
            return
        self._shown = job["id"]
        result = job.get("result") or {}
        self.status.content = f"Throw job #{job['id']}: succeeded"
        self.summary.content = throw_summary(result)
        v = self.view
        with v.studio.session() as s:
            arts = data.job_artifacts(s, job["id"], kind="report")
            art = next((a for a in arts if a["name"] == "throws.json"), None)
            raw = data.artifact_bytes(s, v.studio.settings, int(art["id"])) if art else None
        if raw is None:
            self.first.content = "No throws.json artifact was uploaded."
            return
        self._report = json.loads(raw)
        outcomes = self._report.get("outcomes") or []
        if outcomes:
            self.first.content = throw_outcome(outcomes[0])
            self.again.visible = True
            self._play_report()

    # --- the replay ----------------------------------------------------------------------------

    def _play_report(self) -> None:
        from skills.throws import predicted_path

        rep = self._report
        if rep is None:
            raise ValueError("no finished throw to replay yet")
        first = rep["outcomes"][0]
        replay = first["replay"]
        v = self.view
        scene = v.client.scene
        self.replay.hide()  # hides this section's drawing too
        path = np.asarray(replay["path"], dtype=np.float64)
        fixes = [(float(t), z) for t, z in replay["fixes"]]
        ball = rep["config"]["ball"]
        until = first["lock_t"] if first.get("lock_t") is not None else \
            (fixes[len(fixes) // 2][0] if fixes else 0.0)
        pred = predicted_path(fixes, ball, float(rep.get("sim_dt") or 0.005), float(until))
        with v.client.atomic():
            v.show_editing(False)
            seen = np.array([z for _, z in fixes if z is not None], dtype=np.float32)
            if len(seen):
                self._nodes.append(scene.add_point_cloud("/throw/fixes", seen, colors=FIX_COLOR,
                                                         point_size=0.012))
            line = np.asarray(pred["path"], dtype=np.float32)
            if len(line) >= 2:
                seg = np.stack([line[:-1], line[1:]], axis=1)
                self._nodes.append(scene.add_line_segments("/throw/predicted", seg, PATH_COLOR,
                                                           thickness=0.01))
            for k, b in enumerate(pred["bounces"]):
                self._nodes.append(scene.add_icosphere(f"/throw/bounce_{k}", radius=0.03,
                                                       color=PATH_COLOR, position=b))
            if pred["estimate"] is not None:
                self._nodes.append(scene.add_icosphere("/throw/estimate", radius=0.025,
                                                       color=FIX_COLOR,
                                                       position=pred["estimate"]))
            for k, sk in enumerate(rep.get("skills") or []):
                self._nodes.append(scene.add_icosphere(f"/throw/contact_{k}", radius=0.035,
                                                       color=SKILL_COLOR,
                                                       position=sk["contact"]))
                self._nodes.append(scene.add_label(f"/throw/contact_{k}/label", sk["name"],
                                                   position=np.asarray(sk["contact"]) +
                                                   np.array([0.0, 0.0, 0.08])))
            if first.get("contact_pos") is not None:
                self._nodes.append(scene.add_icosphere("/throw/contact", radius=0.05,
                                                       color=CONTACT_COLOR,
                                                       position=first["contact_pos"]))
            self._ball = ObjectNode(scene, "/throw/ball", BALL_COLOR)
            poses = robot_frames(replay["frames"])
            player = None
            if poses is not None:
                assets = v.studio.robot(rep["robot"])
                self._robot = RobotScene(scene, v.client.atomic, assets.model,
                                         name="/throw/robot", geoms=assets.geoms)
                player = MotionPlayer(assets.model, *poses, rep["joint_names"],
                                      fps=float(rep.get("fps") or 50.0))
            v.frame_camera(path[len(path) // 2] if len(path) else [0, 0, 1])
        shape = {"kind": "ball", "radius": float(ball.get("radius", 0.0335))}
        threading.Thread(target=v.guard(self._play), daemon=True,
                         args=(player, path, shape, float(rep.get("fps") or 50.0),
                               self._generation)).start()

    def _play(self, player: MotionPlayer | None, path: np.ndarray, shape: dict[str, Any],
              fps: float, generation: int) -> None:
        for t in range(len(path)):
            if self.view.closed.is_set() or generation != self._generation:
                return
            if player is not None and self._robot is not None:
                player.show(self._robot, t)
            if self._ball is not None:
                with self.view.client.atomic():
                    self._ball.show(shape, path[t])
            time.sleep(1.0 / fps)
        self.played_frames = len(path)

    def hide(self) -> None:
        self._generation += 1
        for node in self._nodes:
            node.remove()
        self._nodes = []
        if self._robot is not None:
            self._robot.remove()
            self._robot = None
        if self._ball is not None:
            self._ball.remove()
            self._ball = None
