"""Library: create, rename, edit and delete skills, with warnings where a skill is incomplete.

Writes go through ``app.services.skills`` (the same functions as POST/PATCH/DELETE /skills), so
the browser and the REST API can never disagree about what a valid skill is. A skill is the
Mark panel's marks and object (Mark > Object) and the Goal panel's region.
"""

from __future__ import annotations

from typing import Any

from app.services import skills as skills_service

NONE = "(none)"


def skill_warnings(d: dict[str, Any], robots_ok: set[str] | None = None) -> list[str]:
    """Why a stored skill may not train well, in the coach's words."""
    out = []
    nominal = d.get("nominal")
    inter = d.get("interaction") or {}
    goal = d.get("goal") or {}
    if not nominal:
        out.append("no nominal interaction (re-save it from its motion)")
    elif float(nominal.get("speed", 1.0) or 0.0) < 0.05:
        out.append("the link is nearly at rest at contact")
    window = inter.get("window") or [0, 0]
    if window[1] - window[0] < 2:
        out.append("interaction window shorter than 3 frames")
    if all(float(s) == 0.0 for s in goal.get("offset_std") or [0, 0, 0]) \
            and not goal.get("covariance"):
        out.append("goal region is a single point (all std 0)")
    if robots_ok is not None and d.get("robot") not in robots_ok:
        out.append(f"robot {d.get('robot')!r} is not available here")
    return out


def object_label(d: dict[str, Any]) -> str:
    """The library table's object column: kind and success rule, "-" for none."""
    obj = d.get("object") or {}
    kind = obj.get("kind", "none")
    if kind == "none":
        return "-"
    rule = obj.get("success", "none")
    return kind if rule == "none" else f"{kind} ({rule})"


def label(d: dict[str, Any]) -> str:
    return f"#{d['id']} {d['name']}"


class LibraryPanel:
    def __init__(self, view: Any) -> None:
        self.view = view
        gui = view.client.gui
        g = view.guard
        self.table = gui.add_markdown("The library is empty.")
        self.select = gui.add_dropdown("Skill", options=(NONE,))
        self.name = gui.add_text("Skill name", initial_value="")
        self.create = gui.add_button("Create skill")
        self.load = gui.add_button("Load skill")
        self.save = gui.add_button("Save marks and goal")
        self.rename = gui.add_button("Rename skill")
        self.delete = gui.add_button("Delete skill", color="red")
        self.create.on_click(g(self._create))
        self.load.on_click(g(self._load))
        self.save.on_click(g(self._save))
        self.rename.on_click(g(self._rename))
        self.delete.on_click(g(self._delete))
        self._skills: dict[str, dict[str, Any]] = {}

    def selected(self) -> dict[str, Any] | None:
        return self._skills.get(self.select.value)

    def on_snapshot(self, snap: Any) -> None:
        skills = snap.skills
        self._skills = {label(d): d for d in skills}
        options = tuple(self._skills) or (NONE,)
        current = self.select.value
        self.select.options = options
        if current in self._skills:
            self.select.value = current
        if not skills:
            self.table.content = "The library is empty."
            return
        lines = ["| id | name | robot | link | window | warnings | object |",
                 "|---|---|---|---|---|---|---|"]
        for d in skills:
            inter = d.get("interaction") or {}
            warn = "; ".join(skill_warnings(d)) or "ok"
            lines.append(f"| {d['id']} | {d['name']} | {d['robot']} | {inter.get('link', '')} "
                         f"| {inter.get('window', '')} | {warn} | {object_label(d)} |")
        self.table.content = "\n".join(lines)

    def _payload(self) -> dict[str, Any]:
        v = self.view
        if v.motion_id is None:
            raise ValueError("load a motion first (a demo in Demos, or a skill here)")
        inter = v.mark.interaction_dict()
        if inter is None:
            raise ValueError("the interaction window is not valid: see the Mark panel")
        return {"motion_id": v.motion_id, "interaction": inter, "goal": v.goal.goal_dict(),
                "object": v.mark.objects.object_dict()}

    def _create(self, _e: Any) -> None:
        who = self.view.authorize("creating a skill")
        payload = {"name": self.name.value, **self._payload()}
        with self.view.studio.session() as s:
            out = skills_service.create_skill(s, payload, created_by=who)
        self.view.skill_id = out["id"]
        self.view.studio.refresh()
        self.select.value = label(out)
        self.view.notify("Skill created", f"#{out['id']} {out['name']} was added to the library",
                         color="green")

    def _need(self) -> dict[str, Any]:
        d = self.selected()
        if d is None:
            raise ValueError("choose a skill in the list first")
        return d

    def _load(self, _e: Any) -> None:
        d = self._need()
        v = self.view
        v.load_motion(d["motion_id"], label=f"skill {d['name']}")
        v.skill_id = d["id"]
        self.name.value = d["name"]
        v.mark.load(d["interaction"])
        v.mark.objects.load(d.get("object"))
        v.goal.load(d["goal"])

    def _save(self, _e: Any) -> None:
        self.view.authorize("saving a skill")
        d = self._need()
        with self.view.studio.session() as s:
            out = skills_service.update_skill(s, d["id"], self._payload())
        self.view.studio.refresh()
        self.view.notify("Skill saved", f"#{out['id']} {out['name']}", color="green")

    def _rename(self, _e: Any) -> None:
        self.view.authorize("renaming a skill")
        d = self._need()
        with self.view.studio.session() as s:
            out = skills_service.update_skill(s, d["id"], {"name": self.name.value})
        self.view.studio.refresh()
        self.select.value = label(out)
        self.view.notify("Skill renamed", f"#{out['id']} is now {out['name']}", color="green")

    def _delete(self, _e: Any) -> None:
        self.view.authorize("deleting a skill")
        d = self._need()
        with self.view.studio.session() as s:
            skills_service.delete_skill(s, d["id"])
        if self.view.skill_id == d["id"]:
            self.view.skill_id = None
        self.view.studio.refresh()
        self.view.notify("Skill deleted", f"#{d['id']} {d['name']}")
