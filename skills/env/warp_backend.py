"""Physics backend ``mjwarp``: all envs as the worlds of one batched MuJoCo Warp model/data.

Same interface, state layout and sensor convention as ``skills.env.backend.MujocoBackend``
(which it extends for the host-side parts: the state arrays the task views, ``make_states``,
``sensors_of``): the task cannot tell the two apart except by speed and float32 rounding.

* One ``mujoco_warp`` model and data with ``nworld = num_envs``. The randomised model variants
  become per-world model fields: every batchable field in which the variants differ (foot
  friction, the anchor's centre of mass, a mass) gets a leading dim of ``nworld`` holding each
  env's variant, so the physics of env ``i`` is that of ``models[variant_of_env[i]]``.
* Writes (resets, the object, pushes) land in the host state arrays as in the C backend and
  mark their envs; before the next step only the marked worlds are written on the device
  (``mujoco_warp.set_state`` with a per-world mask). A reset world also loses its solver warm
  start, so it continues exactly as a freshly created one would.
* The ``decimation`` substeps record the state and sensors after each one, as
  ``mujoco.rollout`` does; the reported snapshot is the same as the C backend's (sensors of the
  last substep with the state one substep before the end). On a CUDA device the substeps are
  one captured CUDA graph; on warp's CPU device they are plain launches (that device is for
  correctness: it is far slower than the C backend).
* Device buffers are read and written through zero-copy ``wp.to_torch`` views.

``sensors_of`` (the reset rows, computed once per env) stays C MuJoCo's ``mj_forward``: the
same kinematics in float64, so a reset row differs from warp's own only by float32 rounding.
"""

from __future__ import annotations

import contextlib
import dataclasses
import gc
import os
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
import torch

from skills.env.backend import STATE_SPEC, MujocoBackend
from skills.env.schema import SensorLayout
from skills.robots.base import Robot

INSTALL_HINT = "pip install 'mujoco-warp==4.0.0' 'warp-lang==1.20.*'"


def kernel_cache_dir() -> Path:
    """Where warp keeps compiled kernels: ``WARP_CACHE_PATH`` if set, else a per-user cache
    dir, so that only the first run on a machine pays the compile (minutes on a CPU)."""
    env = os.environ.get("WARP_CACHE_PATH")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "tasknpoint" / "warp"


def import_warp() -> tuple[Any, Any]:
    """``(warp, mujoco_warp)``, initialised with the kernel cache; a clear error naming the
    packages when they are not installed."""
    try:
        import mujoco_warp as mjw
        import warp as wp
    except ImportError as e:
        raise RuntimeError(f"physics backend 'mjwarp' needs the packages mujoco-warp and "
                           f"warp-lang, which are not installed ({e}); {INSTALL_HINT}") from e
    wp.config.kernel_cache_dir = str(kernel_cache_dir())  # read by the first ``init``
    wp.config.log_level = wp.LOG_WARNING  # not a line per kernel module loaded
    wp.init()
    return wp, mjw


def batched_fields(mjw: Any, models: list[mujoco.MjModel]) -> dict[str, np.ndarray]:
    """The batchable model fields (leading ``*`` dim in mujoco_warp's Model) in which the
    variants differ, each as an array [K, ...] over the variants."""
    out = {}
    for f in dataclasses.fields(mjw.Model):
        shape = getattr(f.type, "shape", ())
        if not shape or shape[0] != "*" or not hasattr(models[0], f.name):
            continue
        base = np.asarray(getattr(models[0], f.name))
        if not isinstance(getattr(models[0], f.name), np.ndarray) or base.size == 0:
            continue
        stack = np.stack([np.asarray(getattr(m, f.name)) for m in models])
        if not np.all(stack == base):
            out[f.name] = stack
    return out


class WarpBackend(MujocoBackend):
    """N copies of one robot scene as the worlds of one MuJoCo Warp model, stepped together."""

    def __init__(self, models: list[mujoco.MjModel], variant_of_env: np.ndarray,
                 layout: SensorLayout, robot: Robot, decimation: int, device: str = "cpu",
                 nconmax: int = 0, njmax: int = 0):
        super().__init__(models, variant_of_env, layout, robot, decimation, nthread=1)
        wp, mjw = import_warp()
        self._wp, self._mjw = wp, mjw
        if device.startswith("cuda") and not wp.is_cuda_available():
            raise RuntimeError(f"warp device {device!r} asked for, but warp sees no CUDA "
                               "device (use warp_device 'cpu')")
        self.device = wp.get_device(device)
        self._cuda = bool(self.device.is_cuda)
        m, n, dec = self.model, self.num_envs, self.decimation
        self.sig = int(STATE_SPEC)
        with wp.ScopedDevice(self.device):
            self.wm = mjw.put_model(m)
            self._per_world_fields(mjw, models)
            # contacts and constraint rows per world: room for a robot lying on the floor
            nconmax = nconmax or max(64, 4 * m.ngeom)
            njmax = njmax or max(256, 4 * nconmax + m.nv)
            self.wd = mjw.make_data(m, nworld=n, nconmax=nconmax, njmax=njmax)
            self._w_state = wp.zeros((n, self.nstate), dtype=float)
            self._w_out_state = wp.zeros((dec, n, self.nstate), dtype=float)
            self._w_out_sens = wp.zeros((dec, n, max(1, m.nsensordata)), dtype=float)
            self._w_active = wp.zeros(n, dtype=bool)
            nmocap = max(1, m.nmocap)
            self._w_mpos = wp.zeros((dec, n, nmocap), dtype=wp.vec3)
            self._w_mquat = wp.zeros((dec, n, nmocap), dtype=wp.quat)
        to = wp.to_torch
        self._t_state, self._t_active = to(self._w_state), to(self._w_active)
        self._t_out_state, self._t_out_sens = to(self._w_out_state), to(self._w_out_sens)
        self._t_ctrl, self._t_warm = to(self.wd.ctrl), to(self.wd.qacc_warmstart)
        self._t_mpos, self._t_mquat = to(self._w_mpos), to(self._w_mquat)
        self._t_mquat[..., 0] = 1.0  # unit quaternions (wxyz) until the first step sets them
        self._dirty = np.ones(n, dtype=bool)  # worlds whose host state is newer
        self._fresh = np.ones(n, dtype=bool)  # ... and that start over (no warm start)
        self._graph = None
        with self._on_stream():
            self._upload()
        if self._cuda:  # load every kernel, then capture the substeps where CUDA allows it
            self._substeps()  # (a step thrown away: every world is written again below)
            wp.synchronize_device(self.device)
            self._dirty[:] = self._fresh[:] = True
            if wp.is_mempool_enabled(self.device) and wp.is_conditional_graph_supported():
                self._graph = self._capture()

    def _capture(self) -> Any:
        """The substeps as one CUDA graph (the solver's loops are conditional graph nodes).
        Garbage collection is held meanwhile: a warp object freed during the capture would
        record its release into the graph."""
        enabled = gc.isenabled()
        gc.disable()
        try:
            with self._wp.ScopedCapture(device=self.device) as cap:
                self._substeps()
        finally:
            if enabled:
                gc.enable()
        return cap.graph

    def _on_stream(self) -> contextlib.AbstractContextManager:
        """Torch work on warp's stream of the device, so that the two are ordered."""
        if not self._cuda:
            return contextlib.nullcontext()
        return torch.cuda.stream(self._wp.stream_to_torch(self.device.stream))

    def _per_world_fields(self, mjw: Any, models: list[mujoco.MjModel]) -> None:
        """Give each field in which the variants differ one row per world (its env's variant):
        mujoco_warp indexes such fields by ``world % rows``."""
        wp = self._wp
        for name, stack in batched_fields(mjw, models).items():
            arr = getattr(self.wm, name)
            if not np.allclose(arr.numpy()[0], stack[0], rtol=1e-6, atol=1e-7):
                raise ValueError(f"model field {name!r} is transformed by mujoco_warp, so it "
                                 "cannot be randomised per env on the mjwarp backend: switch "
                                 "its randomisation off or train on backend 'mujoco'")
            per_env = stack[self.variant_of_env].astype(arr.numpy().dtype)
            setattr(self.wm, name, wp.array(per_env, dtype=arr.dtype, device=self.device))

    # --- writing state (host arrays as in MujocoBackend; marked worlds go to the device) -------

    def set_rows(self, env_ids: np.ndarray, states: np.ndarray, sensors: np.ndarray,
                 mocap: np.ndarray) -> None:
        super().set_rows(env_ids, states, sensors, mocap)
        self._dirty[env_ids] = True
        self._fresh[env_ids] = True

    def set_object(self, env_ids: np.ndarray, pose: np.ndarray, vel: np.ndarray) -> None:
        super().set_object(env_ids, pose, vel)
        self._dirty[env_ids] = True

    def add_root_velocity(self, env_ids: np.ndarray | None, lin_vel: np.ndarray) -> None:
        super().add_root_velocity(env_ids, lin_vel)
        if self.floating:
            self._dirty[slice(None) if env_ids is None else env_ids] = True

    def _upload(self) -> None:
        """Write the marked worlds' host state on the device (a masked ``set_state``)."""
        if not self._dirty.any():
            return
        ids = torch.from_numpy(np.flatnonzero(self._dirty)).to(self._t_state.device)
        rows = torch.from_numpy(self.state[self._dirty]).to(self._t_state.device)
        self._t_state[ids] = rows.float()
        self._t_active.copy_(torch.from_numpy(self._dirty))
        if self._fresh.any():
            fresh = torch.from_numpy(np.flatnonzero(self._fresh)).to(self._t_warm.device)
            self._t_warm[fresh] = 0.0
        self._mjw.set_state(self.wm, self.wd, self._w_state, self.sig, self._w_active)
        self._dirty[:] = False
        self._fresh[:] = False

    # --- stepping -----------------------------------------------------------------------------

    def _substeps(self) -> None:
        """``decimation`` physics steps, each after placing the mocap root of its substep, and
        the state and sensors after each (device work only: capturable as a graph)."""
        wp, mjw, wm, wd = self._wp, self._mjw, self.wm, self.wd
        for k in range(self.decimation):
            if self.mocap:
                wp.copy(wd.mocap_pos, self._w_mpos[k])
                wp.copy(wd.mocap_quat, self._w_mquat[k])
            mjw.step(wm, wd)
            mjw.get_state(wm, wd, self._w_out_state[k], self.sig)
            if self.model.nsensordata:
                wp.copy(self._w_out_sens[k], wd.sensordata)

    def step(self, targets: np.ndarray, root_pose: np.ndarray | None = None) -> None:
        """Hold the joint-position targets [N,J] for ``decimation`` physics steps in all envs
        (``MujocoBackend.step``: the same arguments, state and sensor snapshot)."""
        with self._on_stream():
            self._step(targets, root_pose)

    def _step(self, targets: np.ndarray, root_pose: np.ndarray | None) -> None:
        self._upload()
        self._t_ctrl.copy_(torch.from_numpy(np.asarray(targets, dtype=np.float32)))
        if self.mocap:
            if root_pose is not None:
                self.mocap_pose[:] = root_pose[:, -1]
                seq = root_pose
            else:
                seq = np.broadcast_to(self.mocap_pose[:, None], (self.num_envs,
                                                                 self.decimation, 7))
            seq = torch.from_numpy(np.ascontiguousarray(seq.transpose(1, 0, 2))).float()
            self._t_mpos[:, :, 0].copy_(seq[..., :3])
            self._t_mquat[:, :, 0].copy_(seq[..., 3:])
        if self._graph is not None:
            self._wp.capture_launch(self._graph)
        else:
            self._substeps()
        out_state, out_sens = self._t_out_state, self._t_out_sens
        if self._cuda:
            out_state, out_sens = out_state.cpu(), out_sens.cpu()
        else:
            self._wp.synchronize_device(self.device)
        np.copyto(self._out_state, out_state.numpy().transpose(1, 0, 2))
        if self.model.nsensordata:
            np.copyto(self._out_sens, out_sens.numpy().transpose(1, 0, 2))
        self._take_substeps()

    def close(self) -> None:
        super().close()
        self._graph = None
