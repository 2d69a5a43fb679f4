"""Worker job handlers, discovered by module (interfaces: "Worker handlers").

Every module in this package with ``KIND: str`` and ``run(ctx: JobContext) -> dict | None`` is
a handler; the worker runs it in a child process. Extra modules (test-only kinds) come from
STUDIO_EXTRA_JOB_MODULES, comma-separated. Modules are imported in the child only, so that a
heavy import (torch, mediapipe) never slows or breaks the worker loop.
"""

from __future__ import annotations

import ast
import importlib.util
import pkgutil
from pathlib import Path


def _static_kind(path: Path) -> str | None:
    """Read ``KIND = "..."`` and check for ``def run`` without importing the module."""
    try:
        tree = ast.parse(path.read_text(encoding="utf-8"))
    except (OSError, SyntaxError, UnicodeDecodeError):
        return None
    kind, has_run = None, False
    for node in tree.body:
        if isinstance(node, ast.Assign | ast.AnnAssign):
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            value = node.value
            if (any(isinstance(t, ast.Name) and t.id == "KIND" for t in targets)
                    and isinstance(value, ast.Constant) and isinstance(value.value, str)):
                kind = value.value
        elif isinstance(node, ast.FunctionDef) and node.name == "run":
            has_run = True
    return kind if has_run else None


def discover(extra: list[str] | None = None) -> dict[str, str]:
    """Kind -> module name, for this package's handlers plus ``extra`` module names."""
    found: dict[str, str] = {}
    for info in pkgutil.iter_modules(__path__):
        path = Path(__path__[0]) / f"{info.name}.py"
        kind = _static_kind(path)
        if kind:
            found[kind] = f"{__name__}.{info.name}"
    for name in extra or []:
        spec = importlib.util.find_spec(name)
        if spec is None or spec.origin is None:
            raise ImportError(f"job module {name!r} not found")
        kind = _static_kind(Path(spec.origin))
        if kind:
            found[kind] = name
    return found
