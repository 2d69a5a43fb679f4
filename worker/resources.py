"""What a worker advertises at registration: CPU cores, GPUs, physics backends.

The server gives a worker only the jobs these can run (storage/queue.py, "scheduling by
resources"). GPUs come from torch.cuda; torch is imported only where an NVIDIA driver is
present, so a CPU-only machine starts its worker without paying for the import. "mjwarp" is
offered when ``mujoco_warp`` imports and a CUDA device exists. ``studio worker`` flags
(``--cpus``, ``--gpus``, ``--device``, ``--backends``) limit what is advertised.
"""

from __future__ import annotations

import importlib
import os
import shutil
from pathlib import Path
from typing import Any

BACKENDS = ("mujoco", "mjwarp")


class ResourceError(ValueError):
    """A flag asks for more than this machine has (the message names it)."""


def cpu_count() -> int:
    """Cores this process may run on (its affinity mask, else the machine's count)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def _nvidia_driver() -> bool:
    return Path("/proc/driver/nvidia/gpus").is_dir() or shutil.which("nvidia-smi") is not None


def detect_gpus() -> list[dict[str, Any]]:
    """Name and memory (MiB) of each CUDA device torch sees (CUDA_VISIBLE_DEVICES applies)."""
    if not _nvidia_driver():
        return []
    try:
        import torch
    except ImportError:
        return []
    if not torch.cuda.is_available():
        return []
    out = []
    for i in range(torch.cuda.device_count()):
        props = torch.cuda.get_device_properties(i)
        out.append({"name": str(props.name)[:200], "memory_mib": int(props.total_memory) >> 20})
    return out


def mjwarp_available() -> bool:
    try:
        importlib.import_module("mujoco_warp")
    except Exception:  # not installed, or its import fails (no warp, no CUDA toolkit)
        return False
    return True


def detect() -> dict[str, Any]:
    """This machine's resources, as the registration's ``resources`` field."""
    gpus = detect_gpus()
    backends = ["mujoco"] + (["mjwarp"] if gpus and mjwarp_available() else [])
    return {"cpus": cpu_count(), "gpus": gpus, "backends": backends}


def advertised(detected: dict[str, Any], cpus: int | None = None, gpus: int | None = None,
               device: str | None = None, backends: list[str] | None = None
               ) -> dict[str, Any]:
    """``detected`` limited by the worker's flags: ``cpus`` (at most the detected count),
    ``gpus`` (the first N; 0: none), ``device`` ("cpu": no GPU, "cuda": a GPU is required),
    ``backends`` (a subset of the detected ones). Asking for more than there is raises
    ResourceError."""
    have = list(detected.get("gpus") or [])
    out_cpus = detected.get("cpus")
    if cpus is not None:
        if cpus < 1:
            raise ResourceError("--cpus must be at least 1")
        if out_cpus is not None and cpus > out_cpus:
            raise ResourceError(f"--cpus {cpus}: this machine has {out_cpus} cores")
        out_cpus = cpus
    if gpus is not None:
        if gpus < 0:
            raise ResourceError("--gpus must be 0 or more")
        if gpus > len(have):
            raise ResourceError(f"--gpus {gpus}: {len(have)} CUDA device(s) detected")
        have = have[:gpus]
    if device == "cpu":
        have = []
    elif device == "cuda" and not have:
        raise ResourceError("--device cuda: no CUDA device detected (or --gpus 0)")
    elif device not in (None, "cpu", "cuda"):
        raise ResourceError(f"--device must be cpu or cuda, not {device!r}")
    offered = [b for b in detected.get("backends") or ["mujoco"]
               if b != "mjwarp" or have]  # mjwarp runs on a CUDA device
    if backends is not None:
        missing = [b for b in backends if b not in offered]
        if missing:
            raise ResourceError(f"--backends: {', '.join(missing)} not available here "
                                f"(available: {', '.join(offered)})")
        if not backends:
            raise ResourceError("--backends needs at least one backend")
        offered = [b for b in offered if b in backends]
    return {"cpus": out_cpus, "gpus": have, "backends": offered}
