"""Goal: the goal region around the contact point, moved with a gizmo and sized with sliders.

The ellipsoid is the truncation region of ``skills.goals.confidence_region``; the points are a
sample of training targets from ``skills.goals.sample_goals``; the coverage line is
``skills.goals.workspace_coverage`` of a workspace box by every skill of the library.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from skills.goals import GoalRegion, confidence_region, sample_goals, workspace_coverage

N_TARGETS = 150
DEFAULT_BOX = ((0.0, -0.8, 0.0), (1.2, 0.8, 1.8))


def ellipsoid_pose(axes: np.ndarray) -> np.ndarray:
    """wxyz of a rotation whose columns are the ellipsoid's principal axes (right-handed)."""
    r = np.asarray(axes, dtype=np.float64).copy()
    if np.linalg.det(r) < 0:
        r[:, 2] = -r[:, 2]
    x, y, z, w = Rotation.from_matrix(r).as_quat()
    return np.array([w, x, y, z])


class GoalPanel:
    def __init__(self, view: Any) -> None:
        self.view = view
        gui = view.client.gui
        g = view.guard
        self._syncing = False
        self.std = [gui.add_slider(f"Std {a} (m)", min=0.0, max=0.5, step=0.01,
                                   initial_value=0.1) for a in "xyz"]
        self.cone = gui.add_slider("Cone (deg)", min=0.0, max=90.0, step=1.0,
                                   initial_value=15.0)
        self.jitter = gui.add_slider("Time jitter (s)", min=0.0, max=0.5, step=0.01,
                                     initial_value=0.05)
        self.confidence = gui.add_slider("Confidence", min=0.5, max=0.999, step=0.001,
                                         initial_value=0.95)
        self.offset = gui.add_vector3("Offset (m)", initial_value=(0.0, 0.0, 0.0), step=0.01)
        self.resample = gui.add_button("Resample targets")
        self.show = gui.add_checkbox("Show goal region", initial_value=True)
        with gui.add_folder("Workspace coverage", expand_by_default=False):
            self.box_min = gui.add_vector3("Box min", initial_value=DEFAULT_BOX[0], step=0.05)
            self.box_max = gui.add_vector3("Box max", initial_value=DEFAULT_BOX[1], step=0.05)
        self.info = gui.add_markdown("Mark an interaction window first.")
        for h in (*self.std, self.cone, self.jitter, self.confidence, self.offset,
                  self.box_min, self.box_max):
            h.on_update(g(self._changed))
        self.resample.on_click(g(lambda _e: self._activate_and_update()))
        self.show.on_update(g(lambda _e: self.set_visible(view.editing_visible)))
        # drawn once the coach shapes the goal (or loads a skill), so that marking stays clear
        self.active = False
        self.region: GoalRegion | None = None
        self.coverage: float | None = None
        self._gizmo = None
        self._nodes: list[Any] = []
        self._rng = np.random.default_rng(0)

    def goal_dict(self) -> dict[str, Any]:
        region = self._region()
        return region.to_dict()

    def _region(self) -> GoalRegion:
        return GoalRegion(offset_mean=np.asarray(self.offset.value, dtype=np.float64),
                          offset_std=np.array([float(s.value) for s in self.std]),
                          confidence=float(self.confidence.value),
                          cone_deg=float(self.cone.value),
                          time_jitter_s=float(self.jitter.value))

    def load(self, goal: dict[str, Any]) -> None:
        region = GoalRegion.from_dict(goal)
        self._syncing = True
        try:
            for s, value in zip(self.std, region.offset_std, strict=True):
                s.value = float(value)
            self.cone.value = float(region.cone_deg)
            self.jitter.value = float(region.time_jitter_s)
            self.confidence.value = float(region.confidence)
            self.offset.value = tuple(float(x) for x in region.offset_mean)
        finally:
            self._syncing = False
        self.active = True
        self._update(resample=True)

    def _changed(self, _e: Any) -> None:
        if not self._syncing:
            self._activate_and_update()

    def _activate_and_update(self) -> None:
        self.active = True
        self._update(resample=True)

    def on_nominal(self) -> None:
        self._update(resample=True)

    def on_snapshot(self, _snap: Any) -> None:
        if self.view.mark.nominal is not None:
            self._update(resample=False)

    def _gizmo_moved(self, _handle: Any) -> None:
        nominal = self.view.mark.nominal
        if nominal is None or self._syncing:
            return
        offset = np.asarray(self._gizmo.position) - nominal.position
        self._syncing = True
        try:
            self.offset.value = tuple(float(x) for x in np.round(offset, 3))
        finally:
            self._syncing = False
        self._update(resample=True, move_gizmo=False)

    def _library_regions(self) -> list[Any]:
        from skills.skill import Skill

        regions = []
        for d in self.view.studio.snapshot.skills:
            if d.get("id") == self.view.skill_id or not d.get("nominal"):
                continue
            try:
                regions.append(Skill.from_dict(d).confidence_region())
            except ValueError:
                continue  # an incomplete skill: the Library panel warns about it
        return regions

    def _update(self, resample: bool = True, move_gizmo: bool = True) -> None:
        v = self.view
        nominal = v.mark.nominal
        if nominal is None:
            self.info.content = "Mark an interaction window first."
            self._clear()
            return
        try:
            region = self._region()
            conf = confidence_region(nominal.position, region)
            box = np.array([self.box_min.value, self.box_max.value], dtype=np.float64)
            coverage = workspace_coverage([*self._library_regions(), conf], box, resolution=20)
        except ValueError as exc:
            self.info.content = f"**Not valid:** {exc}"
            return
        self.region, self.coverage = region, coverage
        self.info.content = (
            f"Goal region: {100 * region.confidence:.1f}% ellipsoid, radii "
            f"{', '.join(f'{r:.2f}' for r in conf.radii)} m, cone {region.cone_deg:g} deg, "
            f"time jitter {region.time_jitter_s:g} s · {N_TARGETS} sampled targets · "
            f"workspace coverage by the library: **{100 * coverage:.1f}%**")
        if not self.active:
            return
        scene = v.client.scene
        with v.client.atomic():
            if resample or not self._nodes:
                self._clear()
                targets = sample_goals(nominal, region, N_TARGETS, self._rng)
                self._nodes.append(scene.add_icosphere(
                    "/goal/ellipsoid", radius=1.0, color=(90, 160, 255), opacity=0.18,
                    subdivisions=3, scale=tuple(float(r) + 1e-4 for r in conf.radii),
                    position=conf.centre, wxyz=ellipsoid_pose(conf.axes)))
                self._nodes.append(scene.add_point_cloud(
                    "/goal/targets", targets.position.astype(np.float32), (30, 60, 200),
                    point_size=0.012, point_shape="circle"))
                lo, hi = box
                corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])
                                    for z in (lo[2], hi[2])])
                edges = [(0, 1), (2, 3), (4, 5), (6, 7), (0, 2), (1, 3), (4, 6), (5, 7),
                         (0, 4), (1, 5), (2, 6), (3, 7)]
                seg = np.stack([corners[[a, b]] for a, b in edges]).astype(np.float32)
                self._nodes.append(scene.add_line_segments("/goal/workspace", seg,
                                                           (150, 150, 150), thickness=0.005))
            if self._gizmo is None:
                self._gizmo = scene.add_transform_controls(
                    "/goal/gizmo", scale=0.25, disable_rotations=True, position=conf.centre)
                self._gizmo.on_update(v.guard(self._gizmo_moved))
            elif move_gizmo:
                self._gizmo.position = conf.centre
        self.set_visible(v.editing_visible)

    def set_visible(self, visible: bool) -> None:
        visible = visible and bool(self.show.value)
        for node in self._nodes:
            node.visible = visible
        if self._gizmo is not None:
            self._gizmo.visible = visible

    def _clear(self) -> None:
        for node in self._nodes:
            node.remove()
        self._nodes = []
        if self._gizmo is not None and self.view.mark.nominal is None:
            self._gizmo.remove()
            self._gizmo = None
