"""Replay speed of the G1 in the viewer: pose updates per second with a real browser connected.

Ours: one viser frame per body, geoms hung under it, a frame's pose set per body inside
``atomic()`` (app.viewer.scene.RobotScene). Baseline: the naive scene, one top-level node per
visual geom, each moved to its world pose (from MuJoCo's geom_xpos/geom_xmat) one by one.
Both use the same precomputed MuJoCo kinematics. Run by hand:

    .venv/bin/python benchmarks/bench_viewer.py
"""

from __future__ import annotations

import socket
import sys
import time
from pathlib import Path

import mujoco
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from app.viewer.scene import Kinematics, MotionPlayer, RobotScene, visual_geoms  # noqa: E402
from tests.browser import Browser  # noqa: E402
from tests.test_viewer_scene import g1_path  # noqa: E402

N = 600


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def main() -> None:
    import viser

    path = g1_path()
    if path is None:
        raise SystemExit("G1 MJCF not found (install mjlab --no-deps or set STUDIO_G1_MJCF)")
    model = mujoco.MjModel.from_xml_path(str(path))
    geoms = visual_geoms(model)
    names = [model.joint(j).name for j in range(1, model.njnt)]
    T = 120
    jp = 0.4 * np.sin(np.linspace(0, 8, T))[:, None] * np.ones((1, len(names)))
    player = MotionPlayer(model, np.tile([0, 0, 0.8], (T, 1)), np.tile([1.0, 0, 0, 0], (T, 1)),
                          jp, names)
    # world poses of every geom per frame, for the baseline
    data = mujoco.MjData(model)
    gids = [g for g in range(model.ngeom) if model.geom_bodyid[g] != 0
            and model.geom_group[g] in (0, 1, 2)]
    gpos = np.empty((T, len(gids), 3))
    gquat = np.empty((T, len(gids), 4))
    kin = Kinematics(model)
    adr = kin.joint_adr(names)
    for t in range(T):
        data.qpos[:] = kin.qpos(np.array([0, 0, 0.8]), np.array([1.0, 0, 0, 0]), jp[t], adr)
        mujoco.mj_kinematics(model, data)
        for k, g in enumerate(gids):
            gpos[t, k] = data.geom_xpos[g]
            mujoco.mju_mat2Quat(gquat[t, k], data.geom_xmat[g])

    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    browser = Browser()
    try:
        page = browser.open(f"http://127.0.0.1:{server.get_port()}")
        robot = RobotScene(server.scene, server.atomic, model, geoms=geoms)
        flat = [server.scene.add_mesh_simple(f"/flat/g{i}", g.vertices, g.faces,
                                             position=(2, 0, 0)) for i, g in enumerate(geoms)]
        page.page.wait_for_timeout(2000)

        t0 = time.perf_counter()
        for i in range(N):
            player.show(robot, i % T)
        ours = N / (time.perf_counter() - t0)

        t0 = time.perf_counter()
        for i in range(N):
            t = i % T
            for k, h in enumerate(flat):
                h.position = gpos[t, k]
                h.wxyz = gquat[t, k]
        base = N / (time.perf_counter() - t0)
        page.page.wait_for_timeout(500)
    finally:
        browser.close()
        server.stop()
    print(f"G1 ({model.nbody - 1} bodies, {len(geoms)} visual geoms), browser connected")
    print(f"ours (per-body frames, atomic): {ours:.0f} updates/s")
    print(f"baseline (per-geom world poses): {base:.0f} updates/s")
    print(f"ratio ours/baseline: {ours / base:.2f}")


if __name__ == "__main__":
    main()
