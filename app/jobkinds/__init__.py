"""Server-side job kinds, discovered by module (interfaces: "Job kinds").

Every module in this package with ``KIND: str`` and ``Config`` (a pydantic v2 model,
extra="forbid", finite bounded numbers) is a job kind; POST /jobs validates ``config`` with
it. An optional ``check(session, skill_ids, config)`` does cross-checks against the database.
What a job needs of its worker (storage.queue.Needs: device, physics backend, minimum GPU
memory) comes from the normalised config at enqueue: the module's ``needs(config)`` if it has
one, else the config's ``device``, ``backend`` and ``min_gpu_memory_mib`` keys where present
(a kind without them needs a cpu worker that runs "mujoco").
Extra modules (test-only kinds) come from STUDIO_EXTRA_JOB_MODULES, comma-separated.
"""

from __future__ import annotations

import importlib
import json
import logging
import pkgutil
from dataclasses import dataclass
from types import ModuleType
from typing import Any

from pydantic import BaseModel, ValidationError
from sqlalchemy.orm import Session

from app.errors import Unprocessable
from storage.queue import DEFAULT_BACKEND, DEVICES, Needs

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class JobKind:
    kind: str
    config_model: type[BaseModel]
    module: ModuleType

    def validate(self, session: Session, skill_ids: list[int], config: dict[str, Any]
                 ) -> dict[str, Any]:
        """The normalised config (defaults filled in); Unprocessable naming the bad field."""
        try:
            # strict, as JSON: "num_envs": "8" or true is refused, not coerced; arrays still
            # fill tuples (the config arrived as JSON; a caller's numpy scalars become numbers)
            model = self.config_model.model_validate_json(
                json.dumps(config, default=_plain), strict=True)
        except TypeError as exc:
            raise Unprocessable(f"invalid config for job kind {self.kind!r}: {exc}") from exc
        except ValidationError as exc:
            raise Unprocessable(f"invalid config for job kind {self.kind!r}: "
                                f"{format_validation(exc)}", errors=clean_errors(exc)) from exc
        normalised = model.model_dump(mode="json")
        check = getattr(self.module, "check", None)
        if check is not None:
            check(session, skill_ids, normalised)
        return normalised

    def needs(self, config: dict[str, Any]) -> Needs:
        """What a job of this kind with the (normalised) ``config`` needs of its worker."""
        own = getattr(self.module, "needs", None)
        if own is not None:
            return own(config)
        return config_needs(config)


def config_needs(config: dict[str, Any]) -> Needs:
    """Needs read off the usual config keys: ``device``, ``backend``, ``min_gpu_memory_mib``."""
    device = config.get("device")
    device = device if device in DEVICES else "cpu"
    backend = config.get("backend")
    backend = backend if isinstance(backend, str) and backend else DEFAULT_BACKEND
    mib = config.get("min_gpu_memory_mib")
    mib = mib if isinstance(mib, int) and not isinstance(mib, bool) and device == "cuda" else None
    return Needs(device=device, backend=backend[:32], min_gpu_memory_mib=mib)


def _plain(value: Any) -> Any:
    """JSON for what a Python caller may pass besides JSON types (numpy scalars and arrays)."""
    if hasattr(value, "tolist"):
        return value.tolist()
    raise TypeError(f"{type(value).__name__} is not JSON")


def clean_errors(exc: ValidationError) -> list[dict[str, Any]]:
    return [{"loc": [str(p) for p in e.get("loc", ())], "msg": e.get("msg", ""),
             "type": e.get("type", "")} for e in exc.errors()]


def format_validation(exc: ValidationError) -> str:
    parts = []
    for e in exc.errors()[:5]:
        loc = ".".join(str(p) for p in e.get("loc", ())) or "(root)"
        parts.append(f"{loc}: {e.get('msg', '')}")
    return "; ".join(parts)


def _modules(extra: list[str]) -> list[ModuleType]:
    mods = []
    for info in pkgutil.iter_modules(__path__):
        mods.append(importlib.import_module(f"{__name__}.{info.name}"))
    for name in extra:
        mods.append(importlib.import_module(name))
    return mods


def discover(extra: list[str] | None = None) -> dict[str, JobKind]:
    """All job kinds: this package's modules plus ``extra`` module names."""
    kinds: dict[str, JobKind] = {}
    for mod in _modules(extra or []):
        kind, config = getattr(mod, "KIND", None), getattr(mod, "Config", None)
        if not isinstance(kind, str) or config is None:
            continue
        if not (isinstance(config, type) and issubclass(config, BaseModel)):
            raise TypeError(f"{mod.__name__}.Config must be a pydantic model")
        if kind in kinds:
            raise ValueError(f"job kind {kind!r} defined twice ({mod.__name__})")
        kinds[kind] = JobKind(kind, config, mod)
    return kinds
