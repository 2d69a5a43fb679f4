"""Interaction windows, goal regions and goal sampling (TaskNPoint, section 3).

A skill generalises from one demonstration by training on targets sampled around its nominal
interaction: position = nominal + offset with offset ~ N(mean, Sigma) truncated to the chi-square
ellipsoid of a confidence level, velocity direction uniform inside a cone around the nominal
direction, contact time jittered. The same ellipsoid is the skill's confidence region, and a
library covers a target workspace when the union of its regions does.

Pure numpy/scipy: the training environment converts the sampled arrays to torch itself.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation
from scipy.stats import chi2

DIM = 3
MAX_STD_M = 5.0  # a goal offset std above this is a typo, not a goal region
MAX_JITTER_S = 5.0


class GoalError(ValueError):
    """A window, goal region or nominal interaction is invalid. ``field`` names the culprit."""

    def __init__(self, field_name: str, message: str) -> None:
        super().__init__(f"{field_name}: {message}")
        self.field = field_name
        self.reason = message


def _vec3(value: Any, field_name: str) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise GoalError(field_name, f"must be 3 numbers, got {value!r}") from exc
    if arr.shape != (DIM,):
        raise GoalError(field_name, f"must be 3 numbers, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise GoalError(field_name, "must be finite numbers")
    return arr


def _number(value: Any, field_name: str) -> float:
    if isinstance(value, bool):
        raise GoalError(field_name, f"must be a number, got {value!r}")
    try:
        x = float(value)
    except (TypeError, ValueError) as exc:
        raise GoalError(field_name, f"must be a number, got {value!r}") from exc
    if not math.isfinite(x):
        raise GoalError(field_name, f"must be finite, got {value!r}")
    return x


def _int(value: Any, field_name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        if isinstance(value, float) and value.is_integer():
            return int(value)
        raise GoalError(field_name, f"must be an integer frame index, got {value!r}")
    return int(value)


# --- interaction window ------------------------------------------------------------------------


@functools.lru_cache(maxsize=64)
def _chi2_ppf(confidence: float) -> float:
    """scipy's ppf costs ~0.5 ms a call and goals are drawn on the env-step path: cache it."""
    return float(chi2.ppf(confidence, DIM))


@dataclass
class InteractionWindow:
    """The few frames that decide a skill's outcome: [first, last] around contact frame t*."""

    link: str
    contact_frame: int
    window: tuple[int, int]

    def __post_init__(self) -> None:
        if not isinstance(self.link, str) or not self.link:
            raise GoalError("interaction.link", "must be a non-empty link name")
        self.contact_frame = _int(self.contact_frame, "interaction.contact_frame")
        try:
            first, last = self.window
        except (TypeError, ValueError) as exc:
            raise GoalError("interaction.window", "must be [first, last] frame indices") from exc
        first = _int(first, "interaction.window")
        last = _int(last, "interaction.window")
        if first > last:
            raise GoalError("interaction.window", f"first frame {first} is after last {last}")
        self.window = (first, last)
        if not first <= self.contact_frame <= last:
            raise GoalError(
                "interaction.contact_frame",
                f"frame {self.contact_frame} is outside its window [{first}, {last}]",
            )

    def check_motion(self, num_frames: int) -> None:
        """Refuse a window that does not lie inside a motion of ``num_frames`` frames."""
        first, last = self.window
        if first < 0 or last >= num_frames:
            raise GoalError(
                "interaction.window",
                f"[{first}, {last}] is outside the motion's frames [0, {num_frames - 1}]",
            )

    def to_dict(self) -> dict[str, Any]:
        return {"link": self.link, "contact_frame": self.contact_frame,
                "window": [self.window[0], self.window[1]]}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> InteractionWindow:
        if not isinstance(d, dict):
            raise GoalError("interaction", "must be an object {link, contact_frame, window}")
        unknown = set(d) - {"link", "contact_frame", "window"}
        if unknown:
            raise GoalError("interaction", f"unknown field(s) {sorted(unknown)}")
        for key in ("link", "contact_frame", "window"):
            if key not in d:
                raise GoalError(f"interaction.{key}", "is required")
        return cls(link=d["link"], contact_frame=d["contact_frame"], window=d["window"])


# --- goal region -------------------------------------------------------------------------------


@dataclass
class GoalRegion:
    """How targets are drawn around the nominal interaction (docs/architecture.md, "Core types").

    ``covariance`` (3x3, symmetric positive semi-definite) overrides ``offset_std`` when given.
    ``confidence`` is the probability mass kept by the truncation ellipsoid.
    """

    offset_mean: np.ndarray = field(default_factory=lambda: np.zeros(DIM))
    offset_std: np.ndarray = field(default_factory=lambda: np.full(DIM, 0.1))
    covariance: np.ndarray | None = None
    confidence: float = 0.95
    cone_deg: float = 15.0
    time_jitter_s: float = 0.05

    def __post_init__(self) -> None:
        self.offset_mean = _vec3(self.offset_mean, "goal.offset_mean")
        if np.max(np.abs(self.offset_mean)) > 10 * MAX_STD_M:
            raise GoalError("goal.offset_mean", "is implausibly far (over 50 m)")
        std = _vec3(self.offset_std, "goal.offset_std")
        if np.any(std < 0):
            raise GoalError("goal.offset_std", f"must be non-negative, got {std.tolist()}")
        if np.any(std > MAX_STD_M):
            raise GoalError("goal.offset_std", f"must be at most {MAX_STD_M} m")
        self.offset_std = std
        if self.covariance is not None:
            try:
                cov = np.asarray(self.covariance, dtype=np.float64)
            except (TypeError, ValueError) as exc:
                raise GoalError("goal.covariance", "must be a 3x3 matrix of numbers") from exc
            if cov.shape != (DIM, DIM):
                raise GoalError("goal.covariance", f"must be 3x3, got shape {cov.shape}")
            if not np.all(np.isfinite(cov)):
                raise GoalError("goal.covariance", "must be finite")
            if not np.allclose(cov, cov.T, atol=1e-9, rtol=1e-6):
                raise GoalError("goal.covariance", "must be symmetric")
            eig = np.linalg.eigvalsh(cov)
            if eig[0] < -1e-12 * max(1.0, float(eig[-1])):
                raise GoalError("goal.covariance",
                                f"must be positive semi-definite (eigenvalue {eig[0]:.3g})")
            if eig[-1] > MAX_STD_M**2:
                raise GoalError("goal.covariance", f"variance above {MAX_STD_M ** 2} m^2")
            self.covariance = 0.5 * (cov + cov.T)
        self.confidence = _number(self.confidence, "goal.confidence")
        if not 0.0 < self.confidence < 1.0:
            raise GoalError("goal.confidence", f"must be in (0, 1), got {self.confidence}")
        self.cone_deg = _number(self.cone_deg, "goal.cone_deg")
        if not 0.0 <= self.cone_deg <= 180.0:
            raise GoalError("goal.cone_deg", f"must be in [0, 180] degrees, got {self.cone_deg}")
        self.time_jitter_s = _number(self.time_jitter_s, "goal.time_jitter_s")
        if not 0.0 <= self.time_jitter_s <= MAX_JITTER_S:
            raise GoalError("goal.time_jitter_s",
                            f"must be in [0, {MAX_JITTER_S}] s, got {self.time_jitter_s}")

    @property
    def cov(self) -> np.ndarray:
        """The offset covariance Sigma (from ``covariance`` or diag(std^2))."""
        if self.covariance is not None:
            return self.covariance.copy()
        return np.diag(self.offset_std**2)

    @property
    def chi2_radius2(self) -> float:
        """Squared Mahalanobis radius k^2 with P(chi2_3 <= k^2) = confidence."""
        return _chi2_ppf(float(self.confidence))

    def principal(self) -> tuple[np.ndarray, np.ndarray]:
        """Eigen-decomposition Sigma = V diag(lam) V^T: (V with axes as columns, sqrt(lam))."""
        lam, vec = np.linalg.eigh(self.cov)
        return vec, np.sqrt(np.clip(lam, 0.0, None))

    def widened(self, factor: float) -> GoalRegion:
        """The region ``factor`` times as wide (std x factor, cone x factor capped at 180)."""
        factor = _number(factor, "factor")
        if factor <= 0:
            raise GoalError("factor", "must be positive")
        return GoalRegion(
            offset_mean=self.offset_mean.copy(),
            offset_std=self.offset_std * factor,
            covariance=None if self.covariance is None else self.covariance * factor**2,
            confidence=self.confidence,
            cone_deg=min(180.0, self.cone_deg * factor),
            time_jitter_s=self.time_jitter_s * factor,
        )

    def to_dict(self) -> dict[str, Any]:
        return {
            "offset_mean": self.offset_mean.tolist(),
            "offset_std": self.offset_std.tolist(),
            "covariance": None if self.covariance is None else self.covariance.tolist(),
            "confidence": self.confidence,
            "cone_deg": self.cone_deg,
            "time_jitter_s": self.time_jitter_s,
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any] | None) -> GoalRegion:
        if d is None:
            return cls()
        if not isinstance(d, dict):
            raise GoalError("goal", "must be an object")
        unknown = set(d) - {"offset_mean", "offset_std", "covariance", "confidence", "cone_deg",
                            "time_jitter_s"}
        if unknown:
            raise GoalError("goal", f"unknown field(s) {sorted(unknown)}")
        defaults = cls()
        return cls(
            offset_mean=d.get("offset_mean", defaults.offset_mean),
            offset_std=d.get("offset_std", defaults.offset_std),
            covariance=d.get("covariance"),
            confidence=d.get("confidence", defaults.confidence),
            cone_deg=d.get("cone_deg", defaults.cone_deg),
            time_jitter_s=d.get("time_jitter_s", defaults.time_jitter_s),
        )


# --- nominal interaction -----------------------------------------------------------------------


@dataclass
class NominalInteraction:
    """The demonstrated interaction at t*: link position, unit velocity direction, axis, time."""

    position: np.ndarray  # [3] world
    direction: np.ndarray  # [3] unit
    axis: np.ndarray  # [3] unit, the link's orientation axis
    time_s: float
    frame: int
    speed: float = 0.0  # |link velocity| at t*, m/s

    def __post_init__(self) -> None:
        self.position = _vec3(self.position, "nominal.position")
        self.direction = _unit(_vec3(self.direction, "nominal.direction"), "nominal.direction")
        self.axis = _unit(_vec3(self.axis, "nominal.axis"), "nominal.axis")
        self.time_s = _number(self.time_s, "nominal.time_s")
        self.frame = _int(self.frame, "nominal.frame")
        self.speed = _number(self.speed, "nominal.speed")

    def to_dict(self) -> dict[str, Any]:
        return {"position": self.position.tolist(), "direction": self.direction.tolist(),
                "axis": self.axis.tolist(), "time_s": self.time_s, "frame": self.frame,
                "speed": self.speed}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> NominalInteraction:
        if not isinstance(d, dict):
            raise GoalError("nominal", "must be an object")
        for key in ("position", "direction", "axis", "time_s", "frame"):
            if key not in d:
                raise GoalError(f"nominal.{key}", "is required")
        return cls(position=d["position"], direction=d["direction"], axis=d["axis"],
                   time_s=d["time_s"], frame=d["frame"], speed=d.get("speed", 0.0))


def _unit(v: np.ndarray, field_name: str) -> np.ndarray:
    n = float(np.linalg.norm(v))
    if n < 1e-9:
        raise GoalError(field_name, "must be a non-zero vector")
    return v / n


# --- sampling ----------------------------------------------------------------------------------


@dataclass
class GoalTargets:
    """A batch of n targets. ``time_offset`` is added to the nominal contact time (seconds)."""

    position: np.ndarray  # [n, 3]
    direction: np.ndarray  # [n, 3] unit
    axis: np.ndarray  # [n, 3] unit
    time_offset: np.ndarray  # [n]

    def __len__(self) -> int:
        return int(self.position.shape[0])


INVERSE_CDF_BELOW = 0.3  # below this confidence, rejection would waste most draws


def sample_truncated_offsets(region: GoalRegion, n: int, rng: np.random.Generator) -> np.ndarray:
    """n offsets ~ N(mean, Sigma) conditioned on the chi-square ellipsoid (exact, vectorised).

    In whitened coordinates z = Sigma^{-1/2} (x - mean) the ellipsoid is the ball |z|^2 <= k^2.
    At the usual confidences (>= 0.3) standard normal z are drawn in batches and those outside
    the ball dropped (expected draws n / confidence; no per-sample inverse CDF). Below that, a
    standard normal is a uniform direction times an independent radius with |z|^2 ~ chi2(3), so
    the truncated radius is drawn directly as |z|^2 = F^{-1}(u * confidence), u ~ U(0, 1).
    Either way z is mapped back through Sigma^{1/2} (eigen-decomposition: a singular Sigma
    is allowed).
    """
    if n < 0:
        raise GoalError("n", "must be non-negative")
    conf = region.confidence
    if conf >= INVERSE_CDF_BELOW:
        k2 = region.chi2_radius2
        parts, have = [], 0
        while have < n:
            m = int((n - have) / conf * 1.05) + 16
            z = rng.standard_normal((m, DIM))
            z = z[np.einsum("ij,ij->i", z, z) <= k2]
            parts.append(z)
            have += len(z)
        z = np.concatenate(parts)[:n] if parts else np.zeros((0, DIM))
    else:
        dirs = rng.standard_normal((n, DIM))
        norms = np.linalg.norm(dirs, axis=1, keepdims=True)
        dirs /= np.where(norms > 0, norms, 1.0)
        r2 = chi2.ppf(rng.random(n) * conf, DIM)
        z = dirs * np.sqrt(r2)[:, None]
    vec, sd = region.principal()
    return region.offset_mean + (z * sd) @ vec.T


def sample_cone(direction: np.ndarray, cone_deg: float, n: int,
                rng: np.random.Generator) -> tuple[np.ndarray, Rotation]:
    """n unit vectors uniform (by solid angle) in the cone around ``direction``.

    Also returns the rotations taking ``direction`` to each sample, so that other vectors rigidly
    attached to the link (its axis) can be turned with it.
    """
    d = direction / np.linalg.norm(direction)
    cos_max = math.cos(math.radians(cone_deg))
    cos_t = 1.0 - rng.random(n) * (1.0 - cos_max)  # uniform in [cos_max, 1]
    sin_t = np.sqrt(np.clip(1.0 - cos_t**2, 0.0, None))
    phi = rng.random(n) * 2.0 * math.pi
    helper = np.array([1.0, 0.0, 0.0]) if abs(d[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(d, helper)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(d, e1)
    out = (cos_t[:, None] * d + sin_t[:, None] * (np.cos(phi)[:, None] * e1
                                                   + np.sin(phi)[:, None] * e2))
    # rotation d -> out: about the unit vector cos(phi) e2 - sin(phi) e1 (= d x perp) by theta
    theta = np.arccos(np.clip(cos_t, -1.0, 1.0))
    rot_axis = np.cos(phi)[:, None] * e2 - np.sin(phi)[:, None] * e1
    rots = Rotation.from_rotvec(rot_axis * theta[:, None])
    return out, rots


def sample_goals(nominal: NominalInteraction, region: GoalRegion, n: int,
                 rng: np.random.Generator | None = None) -> GoalTargets:
    """Draw n training targets around the nominal interaction (vectorised, exact)."""
    rng = rng if rng is not None else np.random.default_rng()
    n = int(n)
    offsets = sample_truncated_offsets(region, n, rng)
    direction, rots = sample_cone(nominal.direction, region.cone_deg, n, rng)
    axis = rots.apply(nominal.axis) if n > 0 else np.zeros((0, DIM))
    axis = np.asarray(axis).reshape(n, DIM)
    jitter = (2.0 * rng.random(n) - 1.0) * region.time_jitter_s
    return GoalTargets(position=nominal.position + offsets, direction=direction, axis=axis,
                       time_offset=jitter)


# --- confidence regions and coverage -----------------------------------------------------------


@dataclass
class ConfidenceRegion:
    """The ellipsoid {x : (x - c)^T Sigma^-1 (x - c) <= k^2}: centre, unit axes (columns), radii."""

    centre: np.ndarray  # [3]
    axes: np.ndarray  # [3, 3], columns are the principal directions
    radii: np.ndarray  # [3], semi-axis lengths (m)

    def contains(self, points: np.ndarray, eps: float = 1e-12) -> np.ndarray:
        """Boolean mask of the points [N, 3] inside the (possibly degenerate) ellipsoid."""
        local = (np.asarray(points, dtype=np.float64) - self.centre) @ self.axes
        inside = np.ones(local.shape[0], dtype=bool)
        q = np.zeros(local.shape[0])
        for i in range(DIM):
            if self.radii[i] > eps:
                q += (local[:, i] / self.radii[i]) ** 2
            else:
                inside &= np.abs(local[:, i]) <= eps
        return inside & (q <= 1.0)

    @property
    def volume(self) -> float:
        return float(4.0 / 3.0 * math.pi * np.prod(self.radii))

    def to_dict(self) -> dict[str, Any]:
        return {"centre": self.centre.tolist(), "axes": self.axes.T.tolist(),
                "radii": self.radii.tolist()}


def confidence_region(nominal_position: Any, region: GoalRegion) -> ConfidenceRegion:
    """The skill's confidence region: where its truncated goal distribution puts targets."""
    centre = _vec3(nominal_position, "nominal.position") + region.offset_mean
    vec, sd = region.principal()
    return ConfidenceRegion(centre=centre, axes=vec, radii=sd * math.sqrt(region.chi2_radius2))


def workspace_coverage(regions: Sequence[ConfidenceRegion], box: Any, resolution: int = 32,
                       ) -> float:
    """Fraction of the box ``[[xmin, ymin, zmin], [xmax, ymax, zmax]]`` inside some region.

    Evaluated on the cell centres of a ``resolution``^3 grid (deterministic; error ~ 1/resolution
    of the surface-to-volume ratio). A box that is flat along an axis is treated as a rectangle.
    """
    try:
        b = np.asarray(box, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise GoalError("box", "must be [[xmin, ymin, zmin], [xmax, ymax, zmax]]") from exc
    if b.shape != (2, DIM) or not np.all(np.isfinite(b)):
        raise GoalError("box", "must be [[xmin, ymin, zmin], [xmax, ymax, zmax]] (finite)")
    if np.any(b[1] < b[0]):
        raise GoalError("box", "max corner is below min corner")
    resolution = int(resolution)
    if not 1 <= resolution <= 256:
        raise GoalError("resolution", "must be in [1, 256]")
    axes = []
    for i in range(DIM):
        if b[1, i] > b[0, i]:
            step = (b[1, i] - b[0, i]) / resolution
            axes.append(b[0, i] + step * (np.arange(resolution) + 0.5))
        else:
            axes.append(np.array([b[0, i]]))
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, DIM)
    covered = np.zeros(grid.shape[0], dtype=bool)
    for reg in regions:
        covered |= reg.contains(grid)
    return float(covered.mean())
