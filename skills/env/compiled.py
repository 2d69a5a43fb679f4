"""How the step runs compiled: the state packed into flat tensors around ``kernels.step``, the
constant tables likewise, ``torch.compile`` and an ahead-of-time (AOTInductor) build cached
on disk under a key that cannot go stale.

A compiled call's fixed cost (guards, buffers, Python glue; cold after the physics has run on
both cores) grows with the number of tensors in and out, so the ~45 named state fields cross
it as three [N, width] tensors (float32, int64, bool) and the tables as one flat tensor per
dtype; inside, they are named views again and ``kernels.step`` runs unchanged. Eagerly, the
same ``kernels.step`` takes the named dicts directly. ``Kernels`` hides the difference from
``TaskEnv``: it takes and returns a state mapping (``dict`` or ``PackedState``) either way.
"""

from __future__ import annotations

import ast
import hashlib
import importlib.util
import logging
import os
import tempfile
import warnings
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import Any, NamedTuple

import torch
import torch.utils._pytree as pytree

from skills.env import kernels as K
from skills.env.kernels import GLOBAL_FIELDS, GROUP_DTYPES, TERM_MAJOR, EventConsts, StepConsts

log = logging.getLogger("studio.env")


class Field(NamedTuple):
    name: str
    group: int
    start: int
    shape: tuple[int, ...]  # per env

    @property
    def width(self) -> int:
        w = 1
        for d in self.shape:
            w *= d
        return w


StateLayout = tuple[tuple[Field, ...], tuple[int, int, int]]
_STATE_LAYOUTS: dict[str, StateLayout] = {}
_FIELDS: dict[str, dict[str, Field]] = {}  # by layout key: the fields by name


def register_state_layout(fields: Iterable[tuple[str, int, tuple[int, ...], Any]]) -> str:
    """The packed layout of these state fields, registered under its content key."""
    widths = [0, 0, 0]
    out = []
    for name, group, shape, _ in fields:
        f = Field(name, group, widths[group], tuple(shape))
        out.append(f)
        widths[group] += f.width
    layout: StateLayout = (tuple(out), (widths[0], widths[1], widths[2]))
    key = hashlib.sha1(repr(layout).encode()).hexdigest()[:20]
    _STATE_LAYOUTS[key] = layout
    _FIELDS[key] = {f.name: f for f in out}
    return key


# Layouts are plain Python data, which a compiled function would otherwise guard field by
# field on every call (~600 guards); ``assume_constant_result`` bakes them into the graph
# instead, keyed by a guarded string (the layout's content key).
@torch._dynamo.assume_constant_result
def state_layout(key: str) -> StateLayout:
    return _STATE_LAYOUTS[key]


def field_view(packed: tuple[torch.Tensor, ...], f: Field) -> torch.Tensor:
    blk = packed[f.group]
    n = blk.shape[0]
    if not f.shape:
        return blk[:, f.start]
    v = blk[:, f.start:f.start + f.width].reshape(n, *f.shape)
    return v.transpose(0, 1) if f.name in TERM_MAJOR else v


def unpack(packed: tuple[torch.Tensor, ...], glob: dict[str, torch.Tensor],
           key: str) -> dict[str, torch.Tensor]:
    fields, _ = state_layout(key)
    return {**{f.name: field_view(packed, f) for f in fields}, **glob}


def pack(st: dict[str, torch.Tensor], key: str
         ) -> tuple[tuple[torch.Tensor, torch.Tensor, torch.Tensor], dict[str, torch.Tensor]]:
    fields, _ = state_layout(key)
    parts: list[list[torch.Tensor]] = [[], [], []]
    for f in fields:
        x = st[f.name]
        if f.name in TERM_MAJOR:
            x = x.transpose(0, 1)
        parts[f.group].append(x.reshape(x.shape[0], -1).to(GROUP_DTYPES[f.group]))
    packed = (torch.cat(parts[0], dim=1), torch.cat(parts[1], dim=1),
              torch.cat(parts[2], dim=1))
    return packed, {k: st[k] for k in GLOBAL_FIELDS}


class PackedState(Mapping[str, torch.Tensor]):
    """The state as three packed tensors and the global fields; reading a name gives a view
    (in-place writes land in the packed tensors)."""

    def __init__(self, packed: tuple[torch.Tensor, ...], glob: dict[str, torch.Tensor],
                 key: str) -> None:
        self.packed, self.glob, self.key = packed, glob, key
        self._fields = _FIELDS[key]

    @classmethod
    def of(cls, st: dict[str, torch.Tensor], key: str) -> PackedState:
        packed, glob = pack(st, key)
        return cls(packed, glob, key)

    def __getitem__(self, name: str) -> torch.Tensor:
        f = self._fields.get(name)
        if f is not None:
            return field_view(self.packed, f)
        return self.glob[name]

    def __iter__(self):  # noqa: ANN204 - Mapping protocol
        yield from self._fields
        yield from self.glob

    def __len__(self) -> int:
        return len(self._fields) + len(self.glob)

    def __contains__(self, name: object) -> bool:
        return name in self._fields or name in self.glob


TABLE_DTYPES = (torch.float32, torch.float64, torch.int64, torch.bool)
TableLayout = tuple[tuple[str, int, int, tuple[int, ...]], ...]  # name, group, start, shape
_TABLE_LAYOUTS: dict[str, TableLayout] = {}


class Tables(NamedTuple):
    """The constant tensors of the step: named views (``views``, what the step reads) of one
    flat tensor per dtype (``flat``, what a compiled call takes) with the layout's ``key``."""

    views: dict[str, torch.Tensor]
    flat: tuple[torch.Tensor, ...]
    key: str

    @classmethod
    def of(cls, tab: dict[str, torch.Tensor]) -> Tables:
        parts: list[list[torch.Tensor]] = [[] for _ in TABLE_DTYPES]
        sizes = [0] * len(TABLE_DTYPES)
        layout = []
        for name, t in tab.items():
            g = TABLE_DTYPES.index(t.dtype)
            layout.append((name, g, sizes[g], tuple(t.shape)))
            parts[g].append(t.reshape(-1))
            sizes[g] += t.numel()
        flat = tuple(torch.cat(p) if p else torch.zeros(0, dtype=d)
                     for p, d in zip(parts, TABLE_DTYPES, strict=True))
        key = hashlib.sha1(repr(tuple(layout)).encode()).hexdigest()[:20]
        _TABLE_LAYOUTS[key] = tuple(layout)
        return cls(table_views(flat, key), flat, key)


@torch._dynamo.assume_constant_result
def table_layout(key: str) -> TableLayout:
    return _TABLE_LAYOUTS[key]


def table_views(flat: tuple[torch.Tensor, ...], key: str) -> dict[str, torch.Tensor]:
    out = {}
    for name, g, start, shape in table_layout(key):
        n = 1
        for d in shape:
            n *= d
        out[name] = flat[g][start:start + n].view(shape)
    return out


# --- the packed entry points (what is compiled) ----------------------------------------------


def packed_step(sens: torch.Tensor, state: torch.Tensor, packed: tuple[torch.Tensor, ...],
                glob: dict[str, torch.Tensor], action: torch.Tensor, u: torch.Tensor,
                tables: tuple[torch.Tensor, ...], tkey: str, skey: str, c: StepConsts,
                e: EventConsts) -> dict[str, Any]:
    """``kernels.step`` on the packed state and the flat tables."""
    out = K.step(sens, state, unpack(packed, glob, skey), action, u,
                 table_views(tables, tkey), c, e)
    out["packed"], out["glob"] = pack(out.pop("st"), skey)
    return out


def packed_events(sens: torch.Tensor, state: torch.Tensor, packed: tuple[torch.Tensor, ...],
                  glob: dict[str, torch.Tensor], reset: torch.Tensor, due: torch.Tensor,
                  fail: torch.Tensor, force_skill: torch.Tensor, force_step: torch.Tensor,
                  u: torch.Tensor, tables: tuple[torch.Tensor, ...], tkey: str, skey: str,
                  c: StepConsts, e: EventConsts) -> dict[str, Any]:
    """``kernels.apply_events`` on the packed state (resets outside a step)."""
    out = K.apply_events(sens, state, unpack(packed, glob, skey), reset, due, fail,
                         force_skill, force_step, u, table_views(tables, tkey), c, e)
    out["packed"], out["glob"] = pack(out.pop("st"), skey)
    return out


class Kernels:
    """``step`` and ``events`` (resets outside a step) on a state mapping, eager or compiled.

    Eagerly they are ``kernels.step`` / ``kernels.apply_events`` on the named state. Compiled,
    the state travels packed (``PackedState``); ``step`` is built ahead of time
    (``AotStep``) on the CPU and falls back to ``torch.compile``, which falls back to a
    plainer compile, then to its eager self, with a warning. Compiled graphs are specialised
    on the inputs' shapes and on the constants, so every environment configuration adds a
    graph to each function's cache; the limit is raised so that a long-lived worker keeps
    compiled code (dynamo's default of 8 would quietly fall back to eager after a few envs)."""

    # compiled with inductor's C++ wrapper: the per-call bookkeeping of these large graphs
    # runs in C++ instead of Python (~100 us a call less when warm); the first compile takes
    # ~35 s longer (then cached on disk). Without a working C++ toolchain: Python wrapper.
    CPP_WRAPPER = ("step", "events")
    RECOMPILE_LIMIT = 64

    def __init__(self, compile: bool) -> None:
        self.compiled = compile
        self._eager: set[str] = set()  # compiled functions that fell back to eager code
        if compile:
            cfg = torch._dynamo.config
            cfg.recompile_limit = max(cfg.recompile_limit, self.RECOMPILE_LIMIT)
            cfg.accumulated_recompile_limit = max(cfg.accumulated_recompile_limit,
                                                  4 * self.RECOMPILE_LIMIT)
            self._jit_step = self._compiled("step", packed_step)
            self._jit_events = self._compiled("events", packed_events)
        self._aot: AotStep | None = None
        self._aot_failed = False

    def state(self, st: dict[str, torch.Tensor], skey: str) -> Mapping[str, torch.Tensor]:
        """The state as the step takes it: the dict itself, or packed when compiled."""
        return PackedState.of(st, skey) if self.compiled else st

    @property
    def step_path(self) -> str:
        """How ``step`` ran (after the first one): "aot" (AOTInductor), "jit"
        (``torch.compile``) or "eager"."""
        if not self.compiled or "step" in self._eager:
            return "eager"
        return "aot" if self._aot is not None else "jit"

    def step(self, sens: torch.Tensor, state: torch.Tensor, st: Any, action: torch.Tensor,
             u: torch.Tensor, tab: Tables, c: StepConsts, e: EventConsts) -> dict[str, Any]:
        if not self.compiled:
            return K.step(sens, state, st, action, u, tab.views, c, e)
        args = (sens, state, st.packed, st.glob, action, u, tab.flat)
        aot = self._aot
        if aot is None or not aot.serves(tab.key, st.key, c, e):
            aot = None
            if not self._aot_failed and sens.device.type == "cpu":
                try:
                    aot = self._aot = AotStep(args, tab.key, st.key, c, e)
                except Exception as exc:  # noqa: BLE001 - any export/compile failure
                    self._aot_failed = True
                    log.warning("ahead-of-time compile of the step failed (%s); using "
                                "torch.compile", exc)
        out = (aot(*args) if aot is not None
               else self._jit_step(*args[:6], tab.flat, tab.key, st.key, c, e))
        out["st"] = PackedState(out.pop("packed"), out.pop("glob"), st.key)
        return out

    def events(self, sens: torch.Tensor, state: torch.Tensor, st: Any, reset: torch.Tensor,
               due: torch.Tensor, fail: torch.Tensor, force_skill: torch.Tensor,
               force_step: torch.Tensor, u: torch.Tensor, tab: Tables, c: StepConsts,
               e: EventConsts) -> dict[str, Any]:
        if not self.compiled:
            return K.apply_events(sens, state, st, reset, due, fail, force_skill, force_step,
                                  u, tab.views, c, e)
        out = self._jit_events(sens, state, st.packed, st.glob, reset, due, fail, force_skill,
                               force_step, u, tab.flat, tab.key, st.key, c, e)
        out["st"] = PackedState(out.pop("packed"), out.pop("glob"), st.key)
        return out

    def _compiled(self, name: str, fn: Callable[..., Any]) -> Callable[..., Any]:
        tries = [{"cpp_wrapper": True}, {}] if name in self.CPP_WRAPPER else [{}]
        compiled = [torch.compile(fn, dynamic=False, options=o) for o in tries]

        def call(*args: Any) -> Any:
            while compiled:
                try:
                    return compiled[0](*args)
                except Exception as exc:  # noqa: BLE001 - any compiler failure: next option
                    log.warning("torch.compile of %s with %s failed (%s); %s", name,
                                tries[len(tries) - len(compiled)], exc,
                                "trying without it" if len(compiled) > 1 else "running eagerly")
                    compiled.pop(0)
            self._eager.add(name)
            return fn(*args)

        return call


# --- the compile cache key --------------------------------------------------------------------

PROJECT_PACKAGES = ("skills",)
_FILE_HASHES: dict[Path, str] = {}


def _file_hash(path: Path) -> str:
    """A source file's hash, read once per process (a file edited after its module was
    imported must not name a package built from the code loaded before)."""
    path = path.resolve()
    if path not in _FILE_HASHES:
        _FILE_HASHES[path] = hashlib.sha256(path.read_bytes()).hexdigest()
    return _FILE_HASHES[path]


def _module_file(name: str, root: Path | None) -> Path | None:
    """A module's source file: under ``root`` (a source tree holding it) if given and found
    there, else where Python would import it from."""
    if root is not None:
        base = root.joinpath(*name.split("."))
        for cand in (base.with_suffix(".py"), base / "__init__.py"):
            if cand.is_file():
                return cand
    try:
        spec = importlib.util.find_spec(name)
    except (ImportError, ValueError):
        return None
    if spec is None or spec.origin in (None, "built-in", "frozen"):
        return None
    return Path(spec.origin) if spec.origin.endswith(".py") else None


def _imports(path: Path, module: str) -> set[str]:
    """The modules a source file imports (absolute and relative imports)."""
    pkg = module if path.name == "__init__.py" else module.rpartition(".")[0]
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_bytes())):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = pkg.split(".")
                parts = parts[:len(parts) - node.level + 1]
                base = ".".join([*parts, base] if base else parts)
            out.add(base)
            out.update(f"{base}.{a.name}" for a in node.names)  # submodules imported by name
    return out


def step_modules(roots: Iterable[str], root: Path | None = None) -> dict[str, Path]:
    """Every project module the step reaches from ``roots`` (module names, e.g. a term's
    module, wherever it lives): the roots and the modules of the project's packages (and of
    the roots' own packages) that they import, transitively, with their source files."""
    roots = list(roots)
    packages = set(PROJECT_PACKAGES) | {r.split(".")[0] for r in roots}
    seen: dict[str, Path] = {}
    todo = roots
    while todo:
        name = todo.pop()
        if name in seen:
            continue
        path = _module_file(name, root)
        if path is None:
            continue
        seen[name] = path
        todo.extend(m for m in _imports(path, name)
                    if m.split(".")[0] in packages and m not in seen)
    return seen


def step_roots(c: StepConsts) -> list[str]:
    """The modules a step starts from: the whole ``skills.env`` package and the module of
    every declared term."""
    env_dir = Path(K.__file__).parent
    roots = [f"skills.env.{p.stem}" for p in sorted(env_dir.glob("*.py"))
             if p.stem != "__init__"]
    terms = [*c.rewards, *c.terminations, *c.outcomes,
             *(t for _, group in c.observations for t in group)]
    roots.extend(t.func.__module__ for t in terms)
    return roots


def source_key(modules: Mapping[str, Path], hashed: bool = True) -> str:
    """The hash of the modules' sources (``hashed``: each file read once per process)."""
    h = hashlib.sha256()
    for name in sorted(modules):
        path = modules[name]
        digest = _file_hash(path) if hashed else hashlib.sha256(path.read_bytes()).hexdigest()
        h.update(f"{name}\0{digest}\0".encode())
    return h.hexdigest()


def _unflattener(spec: pytree.TreeSpec) -> Callable[[list[Any]], Any]:
    """A function that rebuilds the outputs' nesting (dicts and tuples) from the flat list,
    made once for a spec: ``pytree.tree_unflatten`` walks the spec generically on every call
    (~50 us a step when the caches are cold after the physics), nested closures still make a
    call per node; this is one expression, compiled once (the spec's keys are the step's own
    output names, written with ``repr``)."""
    template = pytree.tree_unflatten(list(range(spec.num_leaves)), spec)

    def expr(node: Any) -> str:
        if isinstance(node, dict):
            return "{" + ", ".join(f"{k!r}: {expr(v)}" for k, v in node.items()) + "}"
        if isinstance(node, tuple):
            return "(" + "".join(f"{expr(v)}, " for v in node) + ")"
        if isinstance(node, list):
            return "[" + ", ".join(expr(v) for v in node) + "]"
        if isinstance(node, int):
            return f"flat[{node}]"
        if node is None:
            return "None"
        raise TypeError(f"cannot rebuild an output leaf {node!r}")

    return eval(f"lambda flat: {expr(template)}", {})  # noqa: S307 - our own spec, above


def stable_consts(c: StepConsts) -> tuple[Any, ...]:
    """The constants with each term's function by ``module:name`` (a function's repr holds
    its address, which differs from process to process)."""
    from skills.env.terms import Term, func_name

    def plain(x: Any) -> Any:
        if isinstance(x, Term):
            return (x.name, func_name(x.func), x.params, x.weight, x.kind)
        if isinstance(x, tuple):
            return tuple(plain(v) for v in x)
        return x

    return tuple(plain(v) for v in c)


class AotStep:
    """``packed_step`` for one environment's shapes and constants, compiled ahead of time with
    AOTInductor and called through its C++ runner with a flat list of tensors.

    ``torch.compile``'s call path costs ~240 us more a step on 16 envs (dynamo's cache lookup
    and guards, the compiled region, the wrapper's bookkeeping), a third of the task's whole
    per-step cost. The package is cached on disk (``cache_dir``), keyed by everything the
    graph depends on (``key``): the torch version, the source of every project module the
    step reaches, the constants (terms with their parameters), the layouts and the input
    shapes, so a worker builds it once per env configuration (~1 min).
    """

    def __init__(self, example: tuple[Any, ...], tkey: str, skey: str, c: StepConsts,
                 e: EventConsts) -> None:
        self.tkey, self.skey, self.c, self.e = tkey, skey, c, e
        glob = example[3]
        example = (*example[:3], {k: glob[k] for k in GLOBAL_FIELDS}, *example[4:])
        flat, in_spec = pytree.tree_flatten((example, {}))
        path = self.cache_dir() / f"step-{self.key(flat, tkey, skey, c, e)}.pt2"
        if not path.is_file():
            self._build(example, tkey, skey, c, e, path)
        with warnings.catch_warnings():  # torch's own spec loading warns of its deprecations
            warnings.simplefilter("ignore", FutureWarning)
            loader = torch._inductor.aoti_load_package(str(path)).loader
            stored_in, stored_out = (pytree.treespec_loads(s) for s in loader.get_call_spec())
        if stored_in != in_spec:
            raise RuntimeError(f"the cached step {path} takes other inputs; delete it")
        self._run = loader.run
        self._unflatten = _unflattener(stored_out)
        self._strides = [t.stride() for t in flat]
        self._action_at = len(flat) - len(example[6]) - 2  # the action's index in ``flat``
        self._checked = False

    @staticmethod
    def cache_dir() -> Path:
        from torch._inductor.runtime.cache_dir_utils import cache_dir

        return Path(os.environ.get("STUDIO_AOT_CACHE", Path(cache_dir()) / "studio_aot"))

    @staticmethod
    def key(flat: list[Any], tkey: str, skey: str, c: StepConsts, e: EventConsts) -> str:
        h = hashlib.sha256(torch.__version__.encode())
        h.update(source_key(step_modules(step_roots(c))).encode())
        h.update(repr((tkey, state_layout(skey), stable_consts(c), e)).encode())
        h.update(repr([(tuple(t.shape), t.stride(), t.dtype) for t in flat]).encode())
        return h.hexdigest()[:24]

    @staticmethod
    def _build(example: tuple[Any, ...], tkey: str, skey: str, c: StepConsts, e: EventConsts,
               path: Path) -> None:
        """Export ``packed_step`` with the constants bound, compile it, and move the package
        into place in one rename (concurrent builders of one key leave one good file)."""

        class Step(torch.nn.Module):
            def forward(self, sens, state, packed, glob, action, u, tables):  # noqa: ANN001
                return packed_step(sens, state, packed, glob, action, u, tables, tkey, skey,
                                   c, e)

        def plain(x: Any) -> Any:
            """Copies that are not inference tensors (export traces outside inference mode)
            with the inputs' strides: the sensor and state blocks are column slices of the
            backend's arrays, and the compiled code indexes with the strides it was built for
            (``clone`` would make them contiguous)."""
            return pytree.tree_map(
                lambda t: torch.empty_strided(t.shape, t.stride(), dtype=t.dtype).copy_(t), x)

        path.parent.mkdir(parents=True, exist_ok=True)
        with torch.inference_mode(False), torch.no_grad(), warnings.catch_warnings():
            warnings.simplefilter("ignore", FutureWarning)  # torch's own deprecations
            program = torch.export.export(Step(), plain(example), strict=False)
            fd, tmp = tempfile.mkstemp(suffix=".pt2", dir=path.parent)
            os.close(fd)
            try:
                torch._inductor.aoti_compile_and_package(program, package_path=tmp)
                os.chmod(tmp, 0o644)
                os.replace(tmp, path)
            finally:
                if os.path.exists(tmp):
                    os.unlink(tmp)

    def serves(self, tkey: str, skey: str, c: StepConsts, e: EventConsts) -> bool:
        return c is self.c and e is self.e and tkey == self.tkey and skey == self.skey

    def __call__(self, sens: torch.Tensor, state: torch.Tensor,
                 packed: tuple[torch.Tensor, ...], glob: dict[str, torch.Tensor],
                 action: torch.Tensor, u: torch.Tensor,
                 tables: tuple[torch.Tensor, ...]) -> dict[str, Any]:
        flat = [sens, state, *packed, *(glob[k] for k in GLOBAL_FIELDS), action, u, *tables]
        # the runner does not check its inputs: other strides than it was built for (the
        # sensor and state blocks are column slices) would be read wrongly. After the first
        # call only the action can change them: the rest are the env's own views and tables
        # and the previous call's outputs
        if not self._checked:
            if [t.stride() for t in flat] != self._strides:
                raise RuntimeError(f"step inputs have strides {[t.stride() for t in flat]}, "
                                   f"built for {self._strides}")
            self._checked = True
        elif action.stride() != self._strides[self._action_at]:
            raise RuntimeError(f"the action has strides {action.stride()}, built for "
                               f"{self._strides[self._action_at]}")
        return self._unflatten(self._run(flat))
