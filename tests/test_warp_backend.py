"""The MuJoCo Warp backend (``skills.env.warp_backend``) against C MuJoCo, on warp's CPU device.

Same model, same start and the same PD targets in both backends; the humanoid pinned (mocap
root) and floating. Tolerances: warp computes in float32 where C MuJoCo uses float64, and its
Newton solver stops on a float32 residual, so the two drift apart by rounding; over these 50
control steps (200 substeps, feet on the floor) that measured below 1e-5 in positions and
1e-4 in velocities, and the bounds below leave a factor ~10-100 for other CPUs. A large motion
with impacts (a fall, a swing into a joint limit) amplifies the rounding chaotically, so the
motions here are gentle. The first run compiles warp's kernels (the file took 67 s with an
empty cache on 2 cores, 25 s warm; the cache is per user, see ``kernel_cache_dir``).
"""

from __future__ import annotations

import copy
import importlib.util

import numpy as np
import pytest

from skills.env.backend import MujocoBackend, build_model
from skills.env.warp_backend import INSTALL_HINT, WarpBackend
from skills.robots import get_robot
from skills.robots.scene import build_scene_spec
from tests.helpers import require_or_skip

QPOS_TOL = 1e-4  # rad / m
QVEL_TOL = 2e-3  # rad/s, m/s
N = 4


@pytest.fixture(scope="module")
def robot():
    """The humanoid; skips (fails under STUDIO_REQUIRE_ALL=1) without mujoco_warp."""
    require_or_skip(importlib.util.find_spec("mujoco_warp") is not None,
                    f"mujoco_warp is not installed (backend 'mjwarp'): {INSTALL_HINT}")
    return get_robot("humanoid")


def _model(robot, fixed: bool):
    spec = build_scene_spec(robot, None, timestep=0.005)
    objects = {"body": list(robot.body_names),
               "site": [next(iter(robot.interaction_links.values()))],
               "self_contacts": [(robot.root_body, robot.root_body)]}
    return build_model(robot, spec, objects, root_fixed=fixed)


def _start(backend, robot, rng, lift: float = 0.02):
    """Rows for N envs near the default pose, dropped from ``lift`` above standing."""
    jp = robot.default_joint_pos + rng.uniform(-0.02, 0.02, (N, robot.num_joints))
    rp = np.tile([0.0, 0.0, robot.default_root_height + lift], (N, 1))
    rq = np.tile([1.0, 0.0, 0.0, 0.0], (N, 1))
    st, mo = backend.make_states(jp, np.zeros_like(jp), rp, rq, np.zeros((N, 3)),
                                 np.zeros((N, 3)))
    return st, backend.sensors_of(st, mo), mo


def _targets(robot, amp: np.ndarray, k: int) -> np.ndarray:
    return (robot.default_joint_pos + amp * np.sin(0.2 * k)).astype(np.float32)


def _split(backend, arr: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    nq = backend.model.nq
    return arr[:, 1:1 + nq], arr[:, 1 + nq:1 + nq + backend.model.nv]


@pytest.mark.parametrize("fixed", [True, False], ids=["pinned", "floating"])
def test_warp_follows_c_mujoco(robot, fixed):
    """50 control steps in both backends: states, the snapshot and its sensors agree. Floating,
    the feet stand on the floor (contacts compared) and env 2 is pushed once; pinned, the legs
    swing free (seed 3 is one where they do not touch each other: a foot-foot box contact is
    generated differently by warp's collision code, one contact point where C MuJoCo finds
    two, and a velocity then differs by ~1e-2 for a few steps)."""
    model, layout = _model(robot, fixed)
    var = np.zeros(N, dtype=int)
    c = MujocoBackend([model], var, layout, robot, 4, nthread=1)
    w = WarpBackend([model], var, layout, robot, 4)
    rng = np.random.default_rng(3 if fixed else 1)
    rows = _start(c, robot, rng, lift=0.3 if fixed else 0.02)
    for b in (c, w):
        b.set_rows(np.arange(N), *rows)
    amp = rng.uniform(-0.1, 0.1, (N, robot.num_joints))
    root = None
    if fixed:  # the pinned root is carried slowly forward, one pose per substep
        root = np.tile(rows[2][:, None], (1, 4, 1))
    moved, contacts = 0.0, 0
    for k in range(50):
        if root is not None:
            root[:, :, 0] = 0.002 * (4 * k + np.arange(1, 5))
        if k == 25 and not fixed:  # a push on env 2 (a write of a state the device holds)
            for b in (c, w):
                b.add_root_velocity(np.array([2]), np.array([[0.2, 0.1, 0.0]]))
        for b in (c, w):
            b.step(_targets(robot, amp, k), root)
        for arr in ("state", "obs_state"):
            cq, cv = _split(c, getattr(c, arr))
            wq, wv = _split(w, getattr(w, arr))
            np.testing.assert_allclose(wq, cq, atol=QPOS_TOL, err_msg=f"{arr} qpos, step {k}")
            np.testing.assert_allclose(wv, cv, atol=QVEL_TOL, err_msg=f"{arr} qvel, step {k}")
        np.testing.assert_allclose(w.sensors, c.sensors, atol=QVEL_TOL)
        moved = max(moved, float(np.abs(_split(c, c.state)[1]).max()))
        contacts = max(contacts, int(w.wd.nacon.numpy()[0]))
    assert (contacts == 0) if fixed else (contacts >= N)  # free legs; feet on the floor
    assert moved > 0.1  # the bodies did move: the comparison is not of two resting robots
    assert np.allclose(w.mocap_pose, c.mocap_pose)
    c.close()
    w.close()


def test_masked_reset_restarts_only_its_envs(robot):
    """Reset envs 1 and 3 after 10 steps: they run as from a fresh start, 0 and 2 go on."""
    model, layout = _model(robot, False)
    var = np.zeros(N, dtype=int)
    w = WarpBackend([model], var, layout, robot, 4)
    ref = WarpBackend([model], var, layout, robot, 4)  # never reset
    rng = np.random.default_rng(2)
    rows = _start(w, robot, rng)
    for b in (w, ref):
        b.set_rows(np.arange(N), *rows)
    tg = _targets(robot, rng.uniform(-0.1, 0.1, (N, robot.num_joints)), 5)
    fresh = []
    for k in range(20):
        for b in (w, ref):
            b.step(tg)
        if k < 10:
            fresh.append(ref.state.copy())
        if k == 9:
            ids = np.array([1, 3])
            w.set_rows(ids, rows[0][ids], rows[1][ids], rows[2][ids])
    np.testing.assert_allclose(w.state[[0, 2]], ref.state[[0, 2]], atol=1e-9)
    np.testing.assert_allclose(w.state[[1, 3]], fresh[9][[1, 3]], atol=1e-6)
    assert np.abs(w.state[[1, 3]] - ref.state[[1, 3]]).max() > 1e-3  # they did restart
    w.close()
    ref.close()


def test_per_env_mass_is_simulated_like_c_mujoco(robot):
    """Envs 0 and 1 differ only in the torso's mass: they move apart in warp as in C MuJoCo,
    and each matches its C twin."""
    model, layout = _model(robot, False)
    heavy = copy.copy(model)
    body = model.body(robot.anchor_body).id
    heavy.body_mass[body] *= 2.0
    heavy.body_inertia[body] *= 2.0
    var = np.array([0, 1, 0, 1])
    c = MujocoBackend([model, heavy], var, layout, robot, 4, nthread=1)
    w = WarpBackend([model, heavy], var, layout, robot, 4)
    assert w.wm.body_mass.shape[0] == N  # one row per world
    rng = np.random.default_rng(3)
    st, sens, mo = _start(c, robot, rng)
    st[:] = st[0]  # all envs start alike
    for b in (c, w):
        b.set_rows(np.arange(N), st, sens, mo)
    amp = np.tile(rng.uniform(-0.1, 0.1, robot.num_joints), (N, 1))
    for k in range(20):
        for b in (c, w):
            b.step(_targets(robot, amp, k))
    cq, _ = _split(c, c.state)
    wq, _ = _split(w, w.state)
    assert np.abs(cq[0] - cq[1]).max() > 1e-3  # the mass shows in C MuJoCo
    assert np.abs(wq[0] - wq[1]).max() > 1e-3  # and in warp
    np.testing.assert_allclose(wq, cq, atol=QPOS_TOL)
    c.close()
    w.close()


@pytest.mark.parametrize("example,atol", [("example-kick", 1e-4),
                                           ("example-ball-pickup", 0.03)])
def test_task_env_runs_on_warp_like_on_c_mujoco(robot, example, atol):
    """A TaskEnv with ``backend: "mjwarp"`` (randomised models: per-world centre of mass and
    foot friction) steps like the C backend: finite rewards, the same within tolerance. With
    the ball (elliptic cones, hand-ball contact sensors) the ball rests 0.1 mm deeper in warp's
    soft contact and a hand's contact count can flip a step earlier or later, which moves that
    env's reward by ~1e-2; the ball's position agrees to 1 mm."""
    import torch

    from skills.env.config import EnvConfig, with_object
    from skills.env.task import TaskEnv
    from skills.examples.library import get_example

    ex = get_example(example)
    motion = ex.motion()
    assert ex.robot == robot.name
    skill = ex.skill(motion)
    rewards, ball = {}, {}
    for backend in ("mujoco", "mjwarp"):
        cfg = EnvConfig(num_envs=N, nthread=1, backend=backend, seed=4)
        if skill.object.kind != "none":
            with_object(cfg)
        cfg.randomization.push_vel = 0.0
        env = TaskEnv(robot, [skill], [motion], cfg)
        b = env.backend
        if backend == "mjwarp":
            assert isinstance(b, WarpBackend)
            assert b.wm.geom_friction.shape[0] == N  # randomised per world
        out = []
        actions = torch.zeros(N, robot.num_joints)
        for _ in range(8):
            _, rew, _, _ = env.step(actions)
            out.append(rew.clone())
        rewards[backend] = torch.stack(out)
        if b.has_object:
            ball[backend] = b.state[:, 1 + b.object_qadr:4 + b.object_qadr].copy()
        env.close()
    assert torch.isfinite(rewards["mjwarp"]).all()
    assert rewards["mujoco"].abs().sum() > 0
    torch.testing.assert_close(rewards["mjwarp"], rewards["mujoco"], rtol=1e-3, atol=atol)
    if ball:
        np.testing.assert_allclose(ball["mjwarp"], ball["mujoco"], atol=1e-3)


def test_train_config_selects_mjwarp_on_cuda_only():
    """A train job may ask for mjwarp (needs a worker advertising it) with device 'cuda'; on
    'cpu' it is refused, naming the reason; the env config carries the choice."""
    from pydantic import ValidationError

    from app.jobkinds.train import Config, needs
    from skills.train.job import env_config

    cfg = Config(backend="mjwarp", device="cuda").model_dump()
    assert needs(cfg).backend == "mjwarp"
    env = env_config(cfg)
    assert (env.backend, env.warp_device) == ("mjwarp", "cuda")
    assert env_config(Config().model_dump()).backend == "mujoco"
    with pytest.raises(ValidationError, match="backend 'mjwarp' needs device 'cuda'"):
        Config(backend="mjwarp")
    with pytest.raises(ValidationError, match="mujoco"):
        Config(backend="physx", device="cuda")


def test_cuda_device_without_cuda_is_a_clear_error(robot):
    """Asking for warp's CUDA device where warp sees none names the problem."""
    import warp as wp

    if wp.is_cuda_available():
        pytest.skip("this machine has CUDA (the error path is for machines without it)")
    model, layout = _model(robot, False)
    with pytest.raises(RuntimeError, match="warp device 'cuda:0' asked for, but warp sees no"):
        WarpBackend([model], np.zeros(2, dtype=int), layout, robot, 4, device="cuda:0")


def test_missing_mujoco_warp_is_named():
    """Without mujoco_warp the backend's error names the packages and how to install them."""
    import subprocess
    import sys

    code = ("import sys; sys.modules['mujoco_warp'] = None\n"
            "from skills.env.warp_backend import import_warp\n"
            "try:\n    import_warp()\nexcept RuntimeError as e:\n    print(e)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120, check=True).stdout
    assert "physics backend 'mjwarp' needs the packages mujoco-warp and warp-lang" in out
    assert "pip install 'mujoco-warp==4.0.0'" in out


def _policy_run(checkpoint, motion, backend: str, steps: int = 20):
    """The actor observations (joint state, goal, phase) after ``steps`` policy steps of the
    checkpoint on ``backend``, 2 envs from the same start."""
    from skills.evaluate import policy_env

    env, policy, _ = policy_env(checkpoint, lambda _mid: motion, num_envs=2, nthread=1,
                                backend=backend)
    try:
        obs = env.get_observations()["actor"]
        for _ in range(steps):
            obs, *_ = env.step(policy(obs))
            obs = obs["actor"]
        return obs.clone()
    finally:
        env.close()


def test_a_checkpoint_evaluates_on_the_other_backend(robot, tmp_path):  # noqa: ARG001
    """Trained on one backend, a policy runs on the other: a checkpoint whose env says
    mjwarp on cuda evaluates on C MuJoCo on this CPU machine, and a C MuJoCo checkpoint runs
    on warp; the same policy on the same start gives the same episode within float32. (The
    pinned forehand's reset rows put its soles exactly on the floor, where float32 and float64
    contact decisions differ: see test_pinned_task_env_replays_alike_off_the_contact_tie.)"""
    from dataclasses import replace

    import torch

    from skills.env.config import EnvConfig
    from skills.examples import get_example
    from skills.train.checkpoint import load_checkpoint
    from skills.train.config import PPOConfig
    from skills.train.runner import Trainer

    ex = get_example("example-kick")  # floating root: no sole exactly at the contact tie
    motion = ex.motion()
    skill = ex.skill(motion)
    skill.id, skill.motion_id = 5, 1
    cfg = EnvConfig(num_envs=2, root="floating", action_mode="default", seed=1, nthread=1)
    tiny = PPOConfig(num_steps_per_env=8, num_learning_epochs=1, num_mini_batches=1,
                     actor_hidden_dims=[16], critic_hidden_dims=[16])
    trainer = Trainer(get_robot(ex.robot), [skill], [motion], cfg, tiny)
    try:
        trainer.train(1)
        path = trainer.save(tmp_path / "c.pt")
    finally:
        trainer.close()
    ckpt = load_checkpoint(path)
    ckpt["env_config"] = {**ckpt["env_config"], "backend": "mjwarp", "warp_device": "cuda:0"}
    warp_path = tmp_path / "warp.pt"
    torch.save(ckpt, warp_path)

    final = {name: _policy_run(ck, motion, backend)
             for name, ck, backend in (("c", path, "mujoco"), ("warp-trained", warp_path, "mujoco"),
                                       ("on warp", path, "mjwarp"))}
    torch.testing.assert_close(final["warp-trained"], final["c"])
    torch.testing.assert_close(final["on warp"], final["c"], atol=2e-3, rtol=1e-3)

    # and a real training iteration on warp (its CPU device here, a GPU in production): the
    # checkpoint says mjwarp, and it runs on C MuJoCo as on warp
    trainer = Trainer(get_robot(ex.robot), [skill], [motion],
                      replace(cfg, backend="mjwarp", warp_device="cpu"), tiny)
    try:
        assert type(trainer.env.backend).__name__ == "WarpBackend"
        trainer.train(1)
        trained = trainer.save(tmp_path / "trained-on-warp.pt")
    finally:
        trainer.close()
    assert load_checkpoint(trained)["env_config"]["backend"] == "mjwarp"
    runs = {backend: _policy_run(trained, motion, backend) for backend in ("mujoco", "mjwarp")}
    assert torch.isfinite(runs["mujoco"]).all()
    torch.testing.assert_close(runs["mjwarp"], runs["mujoco"], atol=2e-3, rtol=1e-3)


def _sole_gaps(backend, states: np.ndarray, mocap: np.ndarray) -> np.ndarray:
    """The height of the lowest foot geom above the floor (C MuJoCo, float64) in each row."""
    import mujoco

    m = backend.model
    d = mujoco.MjData(m)
    floor = m.geom("floor").id
    feet = [g for g in range(m.ngeom) if "foot" in m.geom(g).name]
    out = []
    for st, mo in zip(states, mocap, strict=True):
        mujoco.mj_setState(m, d, st, mujoco.mjtState.mjSTATE_FULLPHYSICS)
        d.mocap_pos[0], d.mocap_quat[0] = mo[:3], mo[3:]
        mujoco.mj_kinematics(m, d)
        out.append(min(mujoco.mj_geomDistance(m, d, g, floor, 1.0, None) for g in feet))
    return np.array(out)


@pytest.mark.parametrize("actions", ["zero", "random"])
def test_pinned_task_env_replays_alike_off_the_contact_tie(robot, actions):  # noqa: ARG001
    """The forehand's pinned-root TaskEnv (default action mode) on C MuJoCo, replayed on both
    backends: its reset rows, PD targets and per-substep root poses, resets included, for 20
    steps. Every reset row of this motion stands the soles exactly on the floor (C MuJoCo puts
    them 2e-8 m above it, warp's float32 kinematics 2e-8 m into it), so whether the first
    substep has foot contacts is decided by rounding, and with the root pinned and stiff leg
    servos that decides a knee velocity of ~5 rad/s. Lifted 10 um off that tie (the root's
    path moved up), mocap root, targets, reset rows and sensors agree within float32."""
    import torch

    from skills.env.config import EnvConfig
    from skills.env.task import TaskEnv
    from skills.examples import get_example

    ex = get_example("example-forehand")
    motion = ex.motion()
    racket = get_robot(ex.robot)
    cfg = EnvConfig(num_envs=2, root="fixed", action_mode="default", seed=1, nthread=1)
    env = TaskEnv(racket, [ex.skill(motion)], [motion], cfg)
    b = env.backend
    gaps = _sole_gaps(b, env._ref_states, env._ref_mocap)
    assert np.abs(gaps).max() < 1e-6  # the tie: every row's soles touch the floor
    start = (b.state.copy(), b.sensors.copy(), b.mocap_pose.copy())
    gen = torch.Generator().manual_seed(0)
    nu, plan = b.model.nu, []
    for _ in range(20):  # (targets, root poses, the envs reset after the step and their rows)
        a = torch.zeros(2, env.num_actions)
        if actions == "random":
            a = 0.5 * torch.randn(2, env.num_actions, generator=gen)
        _, _, dones, _ = env.step(a)
        ids = np.flatnonzero(dones.numpy())
        plan.append((b._ctrl[:, 0, :nu].copy(), b._ctrl[:, :, nu:].copy(), ids,
                     (b.state[ids].copy(), b.sensors[ids].copy(), b.mocap_pose[ids].copy())))
    env.close()
    assert sum(len(p[2]) for p in plan) > 0  # the replay crosses resets

    lift = np.array([0.0, 0.0, 1e-5, 0.0, 0.0, 0.0, 0.0])
    var = b.variant_of_env
    c = MujocoBackend(b.models, var, b.layout, racket, cfg.decimation, nthread=1)
    w = WarpBackend(b.models, var, b.layout, racket, cfg.decimation)
    for x in (c, w):
        x.set_rows(np.arange(2), start[0], start[1], start[2] + lift)
    moved = 0.0
    for k, (targets, root, ids, rows) in enumerate(plan):
        for x in (c, w):
            x.step(targets.astype(np.float32), root + lift)
        cq, cv = _split(c, c.state)
        wq, wv = _split(w, w.state)
        np.testing.assert_allclose(wq, cq, atol=QPOS_TOL, err_msg=f"qpos, step {k}")
        np.testing.assert_allclose(wv, cv, atol=QVEL_TOL, err_msg=f"qvel, step {k}")
        np.testing.assert_allclose(w.sensors, c.sensors, atol=QVEL_TOL, err_msg=f"step {k}")
        moved = max(moved, float(np.abs(cv).max()))
        if len(ids):
            for x in (c, w):
                x.set_rows(ids, rows[0], rows[1], rows[2] + lift)
    assert moved > 0.5  # the legs did move (servos pulling them to the default pose)
    c.close()
    w.close()
