"""One train job on several GPUs: one process per GPU, rsl-rl-lib's own multi-GPU training.

``run_distributed`` has ``run_training``'s signature and callbacks. It starts ``world``
rank processes (``python -m skills.train.distributed``, like torchrun: a plain subprocess,
so a daemonic job process may start them) with WORLD_SIZE/RANK/LOCAL_RANK/MASTER_ADDR/
MASTER_PORT set; each builds its env (seed + rank) and an OnPolicyRunner on ``cuda:{rank}``,
whose ``_configure_multi_gpu`` joins the process group and whose PPO broadcasts the
parameters and all-reduces gradients (and the observation normalisers). Only rank 0 reports:
its callbacks travel over a pipe to the calling process, which alone talks to the server;
only rank 0 writes files. Rank 0's stop decision (cancelled, budget) is broadcast each
iteration. A failure of any rank ends the run with that rank's error (``RankFailed``).

``StudioRunner`` is rsl-rl's runner, with one CPU path: without a CUDA device (the tests)
the process group uses ``gloo`` and the device stays "cpu"; everything else is rsl-rl's
(its ``cfg["multi_gpu"]``, PPO's broadcast and gradient reduction).
"""

from __future__ import annotations

import json
import logging
import os
import pickle
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import replace
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any

import torch
from rsl_rl.runners import OnPolicyRunner

LINGER_S = 60.0  # how long the other ranks may take to exit after rank 0's result
RANK_DIR = ".ranks"  # the spec and the ranks' error reports, under the job's workdir
log = logging.getLogger(__name__)


class RankFailed(RuntimeError):
    """A rank process of a distributed run failed; the message is that rank's error."""

    def __init__(self, rank: int, message: str):
        super().__init__(f"rank {rank}: {message}")
        self.rank = rank


class StudioRunner(OnPolicyRunner):
    """rsl-rl's OnPolicyRunner; on a CPU-only machine its multi-GPU setup uses gloo."""

    def _configure_multi_gpu(self) -> None:
        if str(self.device).startswith("cuda") or int(os.getenv("WORLD_SIZE", "1")) <= 1:
            super()._configure_multi_gpu()
            return
        # the CPU path (tests): rsl-rl's own setup, with gloo and no CUDA device
        self.gpu_world_size = int(os.environ["WORLD_SIZE"])
        self.is_distributed = True
        self.gpu_local_rank = int(os.getenv("LOCAL_RANK", "0"))
        self.gpu_global_rank = int(os.getenv("RANK", "0"))
        self.cfg["multi_gpu"] = {"global_rank": self.gpu_global_rank,
                                 "local_rank": self.gpu_local_rank,
                                 "world_size": self.gpu_world_size}
        if not torch.distributed.is_initialized():
            torch.distributed.init_process_group(backend="gloo", rank=self.gpu_global_rank,
                                                 world_size=self.gpu_world_size)


def world() -> tuple[int, int]:
    """(rank, world size) of this process; (0, 1) outside a distributed run."""
    return int(os.getenv("RANK", "0")), int(os.getenv("WORLD_SIZE", "1"))


def rank_device(device: str, rank: int) -> str:
    """The device of a rank: ``cuda:{rank}`` (what rsl-rl requires), else the device."""
    return f"cuda:{rank}" if device.startswith("cuda") else device


def rank_env_config(cfg: Any, rank: int) -> Any:
    """A rank's env config: its own seed, and its own GPU for the env's tensors and for the
    MuJoCo Warp physics (``cuda:{rank}``; the CPU path stays on the CPU)."""
    return replace(cfg, seed=cfg.seed + rank, device=rank_device(cfg.device, rank),
                   warp_device=rank_device(cfg.warp_device, rank))


def agree(code: int) -> int:
    """Rank 0's ``code`` on every rank (a stop decision; no-op outside a distributed run)."""
    if not torch.distributed.is_initialized():
        return code
    flag = torch.tensor([code], dtype=torch.int64, device=_collective_device())
    torch.distributed.broadcast(flag, src=0)
    return int(flag.item())


def param_spread(module: torch.nn.Module) -> float:
    """The largest difference of any parameter or buffer of ``module`` across the ranks
    (0.0 when PPO's gradient reduction keeps them identical, as it should)."""
    state = [t.detach().reshape(-1).double() for t in module.state_dict().values()]
    flat = torch.cat(state).to(_collective_device())
    hi, lo = flat.clone(), flat.clone()
    torch.distributed.all_reduce(hi, op=torch.distributed.ReduceOp.MAX)
    torch.distributed.all_reduce(lo, op=torch.distributed.ReduceOp.MIN)
    return float((hi - lo).max()) if flat.numel() else 0.0


def _collective_device() -> torch.device:
    if torch.distributed.get_backend() == "nccl":
        return torch.device("cuda", torch.cuda.current_device())
    return torch.device("cpu")


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


# --- the calling process ----------------------------------------------------------------------

def run_distributed(skills: list, motions: list, config: dict[str, Any], workdir: Path,
                    on_iteration: Callable[[int, dict[str, float]], bool],
                    on_checkpoint: Callable[[Path, int, dict[str, float]], None],
                    resume_from: Path | None = None, init_from: Path | None = None,
                    on_init: Callable[[dict[str, Any]], None] | None = None,
                    world_size: int | None = None,
                    on_start: Callable[[list[int]], None] | None = None) -> dict[str, Any]:
    """``run_training`` on ``world_size`` (default ``config["gpus"]``) rank processes; the
    callbacks run here, fed by rank 0. ``on_start`` hears the ranks' process ids."""
    n = int(world_size or config.get("gpus", 1))
    workdir = Path(workdir)
    folder = workdir / RANK_DIR
    folder.mkdir(parents=True, exist_ok=True)
    spec = folder / "spec.pkl"
    with spec.open("wb") as f:
        pickle.dump({"skills": skills, "motions": motions, "config": config,
                     "workdir": str(workdir), "resume_from": resume_from,
                     "init_from": init_from}, f)
    to_rank_r, to_rank_w = os.pipe()
    from_rank_r, from_rank_w = os.pipe()
    root = str(Path(__file__).resolve().parents[2])  # `skills` importable from any cwd
    path = os.pathsep.join(p for p in (root, os.environ.get("PYTHONPATH")) if p)
    env = dict(os.environ, WORLD_SIZE=str(n), MASTER_ADDR="127.0.0.1",
               MASTER_PORT=str(free_port()), PYTHONUNBUFFERED="1", PYTHONPATH=path)
    procs: list[subprocess.Popen] = []
    try:
        for rank in range(n):
            fds = (to_rank_r, from_rank_w) if rank == 0 else ()
            cmd = [sys.executable, "-m", "skills.train.distributed", str(spec), str(rank),
                   *(str(fd) for fd in fds)]
            procs.append(subprocess.Popen(
                cmd, env=dict(env, RANK=str(rank), LOCAL_RANK=str(rank)), pass_fds=fds,
                stdout=None if rank == 0 else subprocess.DEVNULL))
        os.close(to_rank_r)
        os.close(from_rank_w)
        to_rank_r = from_rank_w = -1
        if on_start is not None:
            on_start([p.pid for p in procs])
        send = Connection(to_rank_w, readable=False)
        recv = Connection(from_rank_r, writable=False)
        to_rank_w = from_rank_r = -1
        return _serve(procs, send, recv, folder, on_iteration, on_checkpoint, on_init)
    finally:
        for fd in (to_rank_r, to_rank_w, from_rank_r, from_rank_w):
            if fd >= 0:
                os.close(fd)
        for p in procs:
            if p.poll() is None:
                p.kill()
        for p in procs:
            p.wait()


def _serve(procs: list[subprocess.Popen], send: Connection, recv: Connection, folder: Path,
           on_iteration: Callable, on_checkpoint: Callable, on_init: Callable | None
           ) -> dict[str, Any]:
    """Answer rank 0's callbacks until every rank has exited; raise the first failure. Ranks
    still running ``LINGER_S`` after rank 0's result are killed (a stuck teardown)."""
    result: dict[str, Any] | None = None
    done_at = 0.0
    open_ = True
    try:
        while True:
            if any(p.poll() not in (None, 0) for p in procs):
                _raise_failure(procs, folder)
            if open_ and recv.poll(0.1):
                try:
                    kind, *args = recv.recv()
                    if kind == "iteration":
                        send.send(bool(on_iteration(*args) is not False))
                    elif kind == "checkpoint":
                        on_checkpoint(Path(args[0]), *args[1:])
                        send.send(True)
                    elif kind == "init":
                        if on_init is not None:
                            on_init(*args)
                        send.send(True)
                    elif kind == "done":
                        result, done_at = args[0], time.monotonic()
                except (EOFError, BrokenPipeError):  # rank 0 is gone: its exit code tells
                    open_ = False
            elif not open_:
                time.sleep(0.05)
            if all(p.poll() == 0 for p in procs):
                if result is None:
                    raise RankFailed(0, "exited without a result")
                return result
            if result is not None and time.monotonic() - done_at > LINGER_S:
                log.warning("ranks still running %.0f s after the result: killed", LINGER_S)
                return result
    finally:
        send.close()
        recv.close()


def _raise_failure(procs: list[subprocess.Popen], folder: Path) -> None:
    """The failed rank to blame: the first whose error is not the collateral of another's
    (a peer's broken connection), else the lowest failed rank."""
    time.sleep(1.0)  # let the others' collateral errors land
    failed = [(r, p.poll()) for r, p in enumerate(procs) if p.poll() not in (None, 0)]
    reports: dict[int, dict[str, Any]] = {}
    for r, _ in failed:
        path = folder / f"rank{r}.error.json"
        if path.is_file():
            reports[r] = json.loads(path.read_text())

    def cause(r: int, code: int) -> tuple[bool, int]:
        return (reports.get(r, {}).get("collateral", False), r)
    rank, code = min(failed, key=lambda rc: cause(*rc))
    if rank in reports:
        raise RankFailed(rank, reports[rank]["error"])
    if code < 0:
        raise RankFailed(rank, f"killed by signal {signal.Signals(-code).name}")
    raise RankFailed(rank, f"exited with status {code}")


# --- a rank process ---------------------------------------------------------------------------

def _watch_parent() -> None:
    """End this rank when the process that started it is gone (no orphans holding a GPU)."""
    parent = os.getppid()

    def watch() -> None:
        while True:
            time.sleep(1.0)
            if os.getppid() != parent:
                os._exit(70)

    threading.Thread(target=watch, name="parent-watch", daemon=True).start()


def _collateral(exc: BaseException) -> bool:
    """An error from a peer's failure (its connection closed), not this rank's own."""
    dist_error = getattr(torch.distributed, "DistError", ())
    text = str(exc).lower()
    return isinstance(exc, dist_error) or any(
        s in text for s in ("gloo", "nccl", "connection closed", "connection reset"))


def _rank_main(spec_path: str, rank: int, fds: list[int]) -> int:
    from skills.train.job import run_training

    logging.basicConfig(level=logging.INFO if rank == 0 else logging.WARNING,
                        format=f"[rank {rank}] %(levelname)s %(name)s: %(message)s")
    _watch_parent()
    folder = Path(spec_path).parent
    try:
        with open(spec_path, "rb") as f:
            spec = pickle.load(f)
        calls: dict[str, Any] = {}
        if rank == 0:
            recv = Connection(fds[0], writable=False)
            send = Connection(fds[1], readable=False)

            def ask(*msg: Any) -> Any:
                send.send(msg)
                return recv.recv()

            calls = {"on_iteration": lambda it, m: ask("iteration", it, m),
                     "on_checkpoint": lambda p, it, m: ask("checkpoint", str(p), it, m),
                     "on_init": lambda info: ask("init", info)}
        else:
            calls = {"on_iteration": lambda it, m: True,
                     "on_checkpoint": lambda p, it, m: None, "on_init": None}
        result = run_training(spec["skills"], spec["motions"], spec["config"],
                              Path(spec["workdir"]), calls["on_iteration"],
                              calls["on_checkpoint"], resume_from=spec["resume_from"],
                              init_from=spec["init_from"], on_init=calls["on_init"])
        if rank == 0:
            send.send(("done", result))
        return 0
    except BaseException as exc:
        log.exception("failed")
        report = {"error": f"{type(exc).__name__}: {exc}", "collateral": _collateral(exc)}
        (folder / f"rank{rank}.error.json").write_text(json.dumps(report))
        return 1
    finally:
        if torch.distributed.is_initialized():
            torch.distributed.destroy_process_group()


if __name__ == "__main__":
    sys.exit(_rank_main(sys.argv[1], int(sys.argv[2]), [int(a) for a in sys.argv[3:]]))
