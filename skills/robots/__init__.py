"""The robots the studio can simulate: built-in ones and custom robots registered by path.

get_robot(name) -> Robot, list_robots() -> [dict], register_robot(mjcf, profile) -> Robot.
Robots are built once per process and cached (building the G1 compiles its meshes).
Custom robots can also be named for every process (server, workers) with the environment
variable STUDIO_ROBOT_PROFILES: profile files separated by os.pathsep, each with an ``mjcf``
key (a path relative to the profile).
"""

from __future__ import annotations

import os
import threading
from pathlib import Path
from typing import Any

from skills.robots.base import Robot, RobotError
from skills.robots.custom import load_custom_robot
from skills.robots.g1 import build_g1, find_g1_mjcf
from skills.robots.humanoid import HumanoidConfig, build_humanoid

__all__ = ["Robot", "RobotError", "get_robot", "list_robots", "register_robot", "BUILTIN"]

BUILTIN = ("humanoid", "humanoid_racket", "g1")
_cache: dict[str, Robot] = {}
_custom: dict[str, tuple[Path, Path]] = {}
_env_errors: dict[str, str] = {}
_env_loaded: str | None = None
_lock = threading.RLock()


def _load_env_profiles() -> None:
    """Register the robots named by STUDIO_ROBOT_PROFILES (once per distinct value)."""
    global _env_loaded
    value = os.environ.get("STUDIO_ROBOT_PROFILES", "")
    if value == _env_loaded:
        return
    _env_loaded = value
    _env_errors.clear()
    for entry in filter(None, value.split(os.pathsep)):
        prof = Path(entry)
        try:
            from skills.robots.custom import _read_profile

            data = _read_profile(prof)
            if "mjcf" not in data:
                raise RobotError(f"robot profile {prof} lacks 'mjcf' (the model's path)")
            register_robot(prof.parent / str(data["mjcf"]), prof)
        except RobotError as exc:
            _env_errors[str(prof)] = str(exc)


def _build(name: str) -> Robot:
    if name == "humanoid":
        return build_humanoid(HumanoidConfig())
    if name == "humanoid_racket":
        return build_humanoid(HumanoidConfig(racket=True))
    if name == "g1":
        return build_g1()
    if name in _custom:
        return load_custom_robot(*_custom[name])
    known = ", ".join([*BUILTIN, *_custom])
    raise RobotError(f"unknown robot {name!r} (known: {known})")


def get_robot(name: str) -> Robot:
    """The robot called ``name``; RobotError says why when it is unknown or unavailable."""
    if not isinstance(name, str) or not name:
        raise RobotError("robot name must be a non-empty string")
    with _lock:
        _load_env_profiles()
        robot = _cache.get(name)
        if robot is None:
            robot = _build(name)
            _cache[name] = robot
        return robot


def register_robot(mjcf_path: str | Path, profile_path: str | Path) -> Robot:
    """Validate and register a custom robot (MJCF + YAML/JSON profile); returns it."""
    robot = load_custom_robot(Path(mjcf_path), Path(profile_path))
    if robot.name in BUILTIN:
        raise RobotError(f"robot name {robot.name!r} is taken by a built-in robot")
    with _lock:
        _custom[robot.name] = (Path(mjcf_path), Path(profile_path))
        _cache[robot.name] = robot
    return robot


def describe(robot: Robot) -> dict[str, Any]:
    return {
        "name": robot.name,
        "available": True,
        "reason": None,
        "joints": list(robot.joint_names),
        "bodies": list(robot.body_names),
        "interaction_links": list(robot.interaction_links),
        "description": robot.description,
    }


def list_robots() -> list[dict[str, Any]]:
    """Every robot, available or not (then with the reason)."""
    with _lock:
        _load_env_profiles()
    out = []
    for name in [*BUILTIN, *_custom]:
        if name == "g1":
            path, reason = find_g1_mjcf()
            if path is None:
                out.append({"name": "g1", "available": False, "reason": reason, "joints": [],
                            "bodies": [], "interaction_links": [],
                            "description": "Unitree G1, 29 DoF (model file not found)"})
                continue
        try:
            out.append(describe(get_robot(name)))
        except RobotError as exc:
            out.append({"name": name, "available": False, "reason": str(exc), "joints": [],
                        "bodies": [], "interaction_links": [], "description": ""})
    for prof, reason in _env_errors.items():
        out.append({"name": Path(prof).stem, "available": False, "reason": reason, "joints": [],
                    "bodies": [], "interaction_links": [],
                    "description": f"custom robot from {prof}"})
    return out
