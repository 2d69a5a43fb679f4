"""Physics backend ``mujoco``: N MjData stepped in parallel by MuJoCo's own thread pool.

The task (``skills.env.task``) only sees this small interface: write the state of some envs,
set PD targets, step ``decimation`` physics steps, read batched state. Stepping uses
``mujoco.rollout.Rollout`` (a persistent C++ thread pool that releases the GIL); everything the
task needs is read from the sensor blocks (``skills.env.schema``) that ``build_model`` adds to
the scene, so one call returns all of it as arrays.

MuJoCo computes sensors at the start of a step, so the sensor values of the last substep belong
to the state one substep (``sim_dt``) before the end of the control interval. The backend
therefore reports that consistent snapshot (``qpos``/``qvel`` from the same instant) and keeps
the newest state internally to continue the simulation from.
"""

from __future__ import annotations

import os

import mujoco
import numpy as np
from mujoco import rollout

from skills.env.schema import SensorLayout, add_sensors, layout_of
from skills.robots.base import Robot, RobotError
from skills.robots.scene import OBJECT_JOINT, add_pd_servos

STATE_SPEC = mujoco.mjtState.mjSTATE_FULLPHYSICS
_OBJ = mujoco.mjtObj


def build_model(robot: Robot, spec: mujoco.MjSpec, objects: dict[str, list],
                root_fixed: bool = False, sim_dt: float = 0.005, solver_iterations: int = 0,
                solver_ls_iterations: int = 0) -> tuple[mujoco.MjModel, SensorLayout]:
    """Compile the training model from a scene spec (``skills.robots.scene``, edited in place).

    Adds PD position servos on the robot's joints and the sensors of the env's blocks
    (``skills.env.schema``; ``objects`` names each block's objects). ``root_fixed`` makes the
    root a mocap body: the pelvis is not simulated but placed on the reference root pose (set
    per substep through the rollout controls), the joints below it are simulated as usual. Non-zero
    ``solver_iterations`` / ``solver_ls_iterations`` cap the constraint solver (mjlab's tracking
    task uses 10 / 20; MuJoCo's defaults are 100 / 50).
    """
    spec.option.timestep = sim_dt
    if solver_iterations > 0:
        spec.option.iterations = int(solver_iterations)
    if solver_ls_iterations > 0:
        spec.option.ls_iterations = int(solver_ls_iterations)
    root = spec.body(robot.root_body)
    if root is None:
        raise RobotError(f"robot {robot.name!r} has no root body {robot.root_body!r}")
    if root_fixed:
        for key in list(spec.keys):  # keyframes hold the free joint's qpos
            spec.delete(key)
        for joint in list(root.joints):
            if joint.type == mujoco.mjtJoint.mjJNT_FREE:
                spec.delete(joint)
        root.mocap = True
    # PD servos: one position actuator per joint with the profile's gains and effort limit.
    add_pd_servos(spec, robot)
    for name in objects["body"]:
        if spec.body(name) is None:
            raise RobotError(f"robot {robot.name!r}: body {name!r} not in its model")
    for name in objects["site"]:
        if spec.site(name) is None:
            raise RobotError(f"robot {robot.name!r}: site {name!r} not in its model")
    add_sensors(spec, objects)
    model = spec.compile()
    layout = layout_of(model, objects)
    return model, layout


class MujocoBackend:
    """N copies of one robot scene, stepped together; state lives in preallocated arrays."""

    def __init__(self, models: list[mujoco.MjModel], variant_of_env: np.ndarray,
                 layout: SensorLayout, robot: Robot, decimation: int, nthread: int = 0):
        self.models = models
        self.model = models[0]
        self.layout = layout
        self.robot = robot
        self.num_envs = int(len(variant_of_env))
        self.decimation = int(decimation)
        m = self.model
        nthread = nthread or (os.cpu_count() or 1)
        self.nthread = max(1, min(nthread, self.num_envs))
        self._pool = rollout.Rollout(nthread=self.nthread if self.nthread > 1 else 0)
        self._datas = [mujoco.MjData(m) for _ in range(self.nthread)]
        self._scratch = mujoco.MjData(m)
        self.variant_of_env = np.asarray(variant_of_env, dtype=np.int64)
        self._env_models = [models[v] for v in self.variant_of_env]
        self.nstate = mujoco.mj_stateSize(m, STATE_SPEC)
        n = self.num_envs
        self.state = np.zeros((n, self.nstate))
        self._out_state = np.zeros((n, self.decimation, self.nstate))
        self._out_sens = np.zeros((n, self.decimation, m.nsensordata))
        root_id = mujoco.mj_name2id(m, _OBJ.mjOBJ_BODY, robot.root_body)
        self.mocap_id = int(m.body_mocapid[root_id])
        self.mocap = self.mocap_id >= 0
        self.control_spec = int(mujoco.mjtState.mjSTATE_CTRL)
        if self.mocap:
            if m.nmocap != 1:
                raise RobotError("a fixed root needs the scene to have no other mocap bodies")
            self.control_spec |= int(mujoco.mjtState.mjSTATE_MOCAP_POS
                                     | mujoco.mjtState.mjSTATE_MOCAP_QUAT)
        nctrl = m.nu + (7 if self.mocap else 0)
        self._ctrl = np.zeros((n, self.decimation, nctrl))
        self.mocap_pose = np.zeros((n, 7))
        self.mocap_pose[:, 3] = 1.0
        self.obs_state = np.zeros((n, self.nstate))  # snapshot matching ``sensors``
        self.sensors = np.zeros((n, m.nsensordata))
        # state layout (mjSTATE_FULLPHYSICS: time, qpos, qvel, act, warmstart, ...)
        self._qpos0 = 1
        self._qvel0 = 1 + m.nq
        jids = [mujoco.mj_name2id(m, _OBJ.mjOBJ_JOINT, j) for j in robot.joint_names]
        self.joint_qadr = np.array([m.jnt_qposadr[j] for j in jids])
        self.joint_dadr = np.array([m.jnt_dofadr[j] for j in jids])
        self.joint_range = np.array([m.jnt_range[j] for j in jids])
        self.joint_limited = np.array([bool(m.jnt_limited[j]) for j in jids])
        jnt = m.body_jntadr[root_id]
        self.floating = bool(jnt >= 0 and m.jnt_type[jnt] == mujoco.mjtJoint.mjJNT_FREE)
        self.root_qadr = int(m.jnt_qposadr[jnt]) if self.floating else -1
        self.root_dadr = int(m.jnt_dofadr[jnt]) if self.floating else -1
        obj = mujoco.mj_name2id(m, _OBJ.mjOBJ_JOINT, OBJECT_JOINT)
        self.has_object = obj >= 0  # the scene's free object (skills.robots.scene)
        self.object_qadr = int(m.jnt_qposadr[obj]) if self.has_object else -1
        self.object_dadr = int(m.jnt_dofadr[obj]) if self.has_object else -1
        mujoco.mj_getState(m, self._scratch, self.state[0], STATE_SPEC)
        self.state[:] = self.state[0]
        self.obs_state[:] = self.state

    # --- writing state ------------------------------------------------------------------------

    def make_states(self, joint_pos: np.ndarray, joint_vel: np.ndarray,
                    root_pos: np.ndarray | None = None, root_quat: np.ndarray | None = None,
                    root_lin_vel: np.ndarray | None = None,
                    root_ang_vel_local: np.ndarray | None = None,
                    object_pose: np.ndarray | None = None,
                    object_vel_local: np.ndarray | None = None,
                    ) -> tuple[np.ndarray, np.ndarray]:
        """Full physics states [M, nstate] (zero warm start) and root poses [M, 7] for M
        robot states given by joint and (optional) root coordinates, and the object's pose
        [M, 7] (pos, quat wxyz) and velocity [M, 6] (world linear, body-frame angular, as
        MuJoCo's free joint holds them) where the scene has one."""
        m = len(joint_pos)
        st = np.zeros((m, self.nstate))
        st[:, self._qpos0:self._qpos0 + self.model.nq] = self.model.qpos0
        st[:, self._qpos0 + self.joint_qadr] = joint_pos
        st[:, self._qvel0 + self.joint_dadr] = joint_vel
        mocap = np.zeros((m, 7))
        mocap[:, 3] = 1.0
        if root_pos is not None:
            mocap[:, :3], mocap[:, 3:] = root_pos, root_quat
            if self.floating:
                q, d = self._qpos0 + self.root_qadr, self._qvel0 + self.root_dadr
                st[:, q:q + 3] = root_pos
                st[:, q + 3:q + 7] = root_quat
                st[:, d:d + 3] = root_lin_vel
                st[:, d + 3:d + 6] = root_ang_vel_local
        if self.has_object and object_pose is not None:
            q, d = self._qpos0 + self.object_qadr, self._qvel0 + self.object_dadr
            st[:, q:q + 7] = object_pose
            st[:, d:d + 6] = object_vel_local
        return st, mocap

    def sensors_of(self, states: np.ndarray, mocap: np.ndarray,
                   models: list[mujoco.MjModel] | None = None) -> np.ndarray:
        """The sensor rows [M, nsensordata] MuJoCo computes (mj_forward) in each state, with
        the base model or one model per state."""
        d = self._scratch
        out = np.empty((len(states), self.model.nsensordata))
        for i, st in enumerate(states):
            m = self.model if models is None else models[i]
            mujoco.mj_setState(m, d, st, STATE_SPEC)
            if self.mocap:
                d.mocap_pos[0], d.mocap_quat[0] = mocap[i, :3], mocap[i, 3:]
            mujoco.mj_forward(m, d)
            out[i] = d.sensordata
        return out

    def set_rows(self, env_ids: np.ndarray, states: np.ndarray, sensors: np.ndarray,
                 mocap: np.ndarray) -> None:
        """Reset envs to precomputed states and their sensor rows (``make_states`` /
        ``sensors_of``): three array writes, no MuJoCo call on the step's path."""
        self.state[env_ids] = states
        self.obs_state[env_ids] = states
        self.sensors[env_ids] = sensors
        if self.mocap:
            self.mocap_pose[env_ids] = mocap

    def set_object(self, env_ids: np.ndarray, pose: np.ndarray, vel: np.ndarray) -> None:
        """Put the free object of some envs in a state: ``pose`` [M, 7] (position, quat wxyz),
        ``vel`` [M, 6] (world linear, local angular: MuJoCo's free joint)."""
        if not self.has_object:
            raise RuntimeError("this scene has no object")
        q, d = self._qpos0 + self.object_qadr, self._qvel0 + self.object_dadr
        for arr in (self.state, self.obs_state):
            arr[env_ids, q:q + 7] = pose
            arr[env_ids, d:d + 6] = vel

    def substep_object_pos(self) -> np.ndarray:
        """The object's position [N, decimation, 3] after each physics step of the last
        ``step`` (a tracker samples it faster than the policy runs)."""
        q = self._qpos0 + self.object_qadr
        return self._out_state[:, :, q:q + 3]

    def add_root_velocity(self, env_ids: np.ndarray | None, lin_vel: np.ndarray) -> None:
        """A push: add a world-frame linear velocity to the base of some envs (None: all,
        ``lin_vel`` [N, 3] with zero rows for the envs not pushed)."""
        if not self.floating:
            return
        d = self._qvel0 + self.root_dadr
        if env_ids is None:
            self.state[:, d:d + 3] += lin_vel
        elif len(env_ids):
            self.state[env_ids, d:d + 3] += lin_vel

    # --- stepping -----------------------------------------------------------------------------

    def step(self, targets: np.ndarray, root_pose: np.ndarray | None = None) -> None:
        """Hold the joint-position targets [N,J] for ``decimation`` physics steps in all envs.

        With a fixed (mocap) root, ``root_pose`` [N, decimation, 7] (pos, quat wxyz) places the
        root at each substep; without it the root stays where it is.
        """
        nu = self.model.nu
        self._ctrl[:, :, :nu] = targets[:, None, :]
        if self.mocap:
            if root_pose is not None:
                self._ctrl[:, :, nu:] = root_pose
                self.mocap_pose[:] = root_pose[:, -1]
            else:
                self._ctrl[:, :, nu:] = self.mocap_pose[:, None, :]
        self._pool.rollout(self._env_models, self._datas, self.state, self._ctrl,
                           control_spec=self.control_spec, nstep=self.decimation,
                           state=self._out_state, sensordata=self._out_sens, skip_checks=True)
        self._take_substeps()

    def _take_substeps(self) -> None:
        """From the substeps' states and sensors (``_out_state``/``_out_sens``): the newest
        state to continue from, and the consistent snapshot the task observes (module doc)."""
        np.copyto(self.state, self._out_state[:, -1])
        np.copyto(self.sensors, self._out_sens[:, -1])
        if self.decimation > 1:
            np.copyto(self.obs_state, self._out_state[:, -2])
        else:
            np.copyto(self.obs_state, self.state)  # decimation 1: sensors lag one step

    def close(self) -> None:
        self._pool.close()
