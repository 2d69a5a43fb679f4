"""Batched rotation helpers on torch tensors; quaternions are (w, x, y, z) like MuJoCo.

The per-step task math works on rotation matrices: with them a frame change is one matmul, an
orientation error one trace, and a 6D encoding a slice, which keeps the number of (small,
overhead-bound) torch kernels per step low. Quaternions are converted with one bilinear map.
"""

from __future__ import annotations

import math

import torch

# R(q)[i, j] = sum_ab q_a q_b C[a*4+b, i*3+j]  (the quadratic form of a unit quaternion)
_C = torch.zeros(16, 9, dtype=torch.float64)
_W, _X, _Y, _Z = 0, 1, 2, 3


def _add(i: int, j: int, a: int, b: int, c: float) -> None:
    _C[a * 4 + b, i * 3 + j] += c


for _i in range(3):  # diagonal: 1 - 2(y^2 + z^2) = w^2 + x^2 - y^2 - z^2 for unit q
    for _a in range(4):
        _add(_i, _i, _a, _a, 1.0 if _a in (0, 1 + _i) else -1.0)
for (_i, _j, _p, _q, _r, _sg) in ((0, 1, _X, _Y, _Z, -1), (1, 0, _X, _Y, _Z, 1),
                                  (0, 2, _X, _Z, _Y, 1), (2, 0, _X, _Z, _Y, -1),
                                  (1, 2, _Y, _Z, _X, -1), (2, 1, _Y, _Z, _X, 1)):
    # off-diagonal: 2(p q -/+ w r)
    _add(_i, _j, _p, _q, 1.0)
    _add(_i, _j, _q, _p, 1.0)
    _add(_i, _j, _W, _r, float(_sg))
    _add(_i, _j, _r, _W, float(_sg))
_CACHE: dict[tuple, torch.Tensor] = {}


def _coef(like: torch.Tensor) -> torch.Tensor:
    key = (like.dtype, like.device)
    if key not in _CACHE:
        _CACHE[key] = _C.to(dtype=like.dtype, device=like.device)
    return _CACHE[key]


def mm(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """``a @ b`` for small trailing matrices (3x3 frames, [B, 3] vector blocks). Under
    ``torch.compile`` it is a broadcast multiply-sum, which inductor fuses into its loops: its
    batched-matmul call on thousands of 3x3 matrices costs more than the arithmetic (about
    half of the fused step at 128 envs). Eagerly, one matmul kernel is the cheaper form."""
    if torch.compiler.is_compiling():
        return (a.unsqueeze(-1) * b.unsqueeze(-3)).sum(-2)
    return a @ b


def quat_to_mat(q: torch.Tensor) -> torch.Tensor:
    """Rotation matrices [..., 3, 3] of unit quaternions [..., 4] (two kernels)."""
    outer = (q[..., :, None] * q[..., None, :]).reshape(*q.shape[:-1], 16)
    return mm(outer, _coef(q)).reshape(*q.shape[:-1], 3, 3)


def quat_mul(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    aw, ax, ay, az = a.unbind(-1)
    bw, bx, by, bz = b.unbind(-1)
    return torch.stack((
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ), dim=-1)


def quat_conj(q: torch.Tensor) -> torch.Tensor:
    return torch.cat((q[..., :1], -q[..., 1:]), dim=-1)


def quat_apply(q: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """Rotate vectors v by unit quaternions q (broadcasting over leading dims)."""
    w, xyz = q[..., :1], q[..., 1:]
    xyz = xyz.expand_as(v)
    t = 2.0 * torch.cross(xyz, v, dim=-1)
    return v + w * t + torch.cross(xyz, t, dim=-1)


def quat_apply_inverse(q: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    return quat_apply(quat_conj(q), v)


def yaw_quat(q: torch.Tensor) -> torch.Tensor:
    """The heading part of q: a rotation about world z only."""
    w, x, y, z = q.unbind(-1)
    yaw = torch.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    zero = torch.zeros_like(yaw)
    return torch.stack((torch.cos(yaw / 2), zero, zero, torch.sin(yaw / 2)), dim=-1)


def mat_angle(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """The rotation angle (rad) between rotation matrices a and b [..., 3, 3]."""
    tr = torch.sum(a * b, dim=(-1, -2))  # trace(a^T b)
    return torch.acos(((tr - 1.0) * 0.5).clamp(-1.0, 1.0))


def yaw_mat(r: torch.Tensor) -> torch.Tensor:
    """The heading of rotation matrices [..., 3, 3] as rotations about world z."""
    c, s = r[..., 0, 0], r[..., 1, 0]
    inv = torch.rsqrt((c * c + s * s).clamp(min=1e-12))
    c, s = c * inv, s * inv
    zero, one = torch.zeros_like(c), torch.ones_like(c)
    return torch.stack((c, -s, zero, s, c, zero, zero, zero, one), dim=-1).reshape(
        *c.shape, 3, 3)


def relative_yaw(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """yaw(a) @ yaw(b)^T for rotation matrices [N,3,3]: the heading difference as a matrix."""
    h = torch.stack((a[:, 0, 0], a[:, 1, 0], b[:, 0, 0], b[:, 1, 0]), dim=-1)
    h = h.reshape(-1, 2, 2)
    h = h * torch.rsqrt((h * h).sum(-1, keepdim=True).clamp(min=1e-12))
    c1, s1, c2, s2 = h.reshape(-1, 4).unbind(-1)
    c, s = c1 * c2 + s1 * s2, s1 * c2 - c1 * s2
    zero, one = torch.zeros_like(c), torch.ones_like(c)
    return torch.stack((c, -s, zero, s, c, zero, zero, zero, one), dim=-1).reshape(-1, 3, 3)


def mat_6d(r: torch.Tensor) -> torch.Tensor:
    """The first two columns of rotation matrices: a continuous orientation encoding."""
    return r[..., :, :2].transpose(-1, -2).reshape(*r.shape[:-2], 6)


def angle_between(a: torch.Tensor, b: torch.Tensor, eps: float = 1e-8) -> torch.Tensor:
    """Angle (rad) between vectors a and b along the last dim (0 where either is ~zero)."""
    nn = torch.sum(a * a, dim=-1) * torch.sum(b * b, dim=-1)
    cos = torch.sum(a * b, dim=-1) / torch.sqrt(nn.clamp(min=eps * eps))
    return torch.acos(cos.clamp(-1.0, 1.0))


def aim_weight(t: torch.Tensor, t_contact: torch.Tensor, win_hi: torch.Tensor,
               ramp: float) -> torch.Tensor:
    """[N] how far into its aim an env is: 0 -> 1 over a raised cosine in the ``ramp`` s
    before the target time, 1 until the window closes, back to 0 over ``ramp`` s after it
    (the target lead's weight, and how far the link's termination height follows the
    target)."""
    r = max(float(ramp), 1e-6)
    up = ((t - t_contact) / r + 1.0).clamp(0.0, 1.0)
    down = (1.0 - (t - win_hi) / r).clamp(0.0, 1.0)
    return 0.5 - 0.5 * torch.cos(math.pi * torch.minimum(up, down))
