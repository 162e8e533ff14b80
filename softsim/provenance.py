"""Provenance of a result: the software versions and the device that produced it.

A scene records :func:`provenance` in its ``metrics.json`` (``scenes.arm_square.run_arm_square``), so that
a number can be traced to the code and the machine behind it. Nothing here imports torch or Warp: the
versions come from the installed packages' metadata (``importlib.metadata``), and the card's name is asked
of torch or Warp only when the process has imported them already.
"""

from __future__ import annotations

import importlib.metadata
import platform
import sys

__all__ = ["DISTRIBUTIONS", "provenance", "versions"]

DISTRIBUTIONS = {"softsim": "softsim", "warp": "warp-lang", "torch": "torch", "numpy": "numpy"}
"""Key in :func:`versions` -> the distribution (the name pip installs) whose version it reports."""


def _version(distribution: str) -> str | None:
    try:
        return importlib.metadata.version(distribution)
    except importlib.metadata.PackageNotFoundError:
        return None


def versions() -> dict:
    """The versions behind a result.

    Returns:
        ``{"softsim", "warp", "torch", "numpy": installed version or None if not installed, "python":
        e.g. "3.11.9", "platform": e.g. "Linux-6.8.0-x86_64-with-glibc2.39"}``.
    """
    out: dict = {key: _version(distribution) for key, distribution in DISTRIBUTIONS.items()}
    out["python"] = platform.python_version()
    out["platform"] = platform.platform()
    return out


def _card_name(device: str) -> str | None:
    """The name of CUDA device ``device`` ("cuda" or "cuda:N") from torch or Warp, if loaded; else None."""
    suffix = device.partition(":")[2]
    if suffix and not suffix.isdigit():
        return None
    index = int(suffix or 0)
    torch = sys.modules.get("torch")
    try:
        if torch is not None and torch.cuda.is_available():
            return str(torch.cuda.get_device_name(index))
    except Exception:  # a CPU-only build, a driver error, an index torch does not see: no name, no failure
        pass
    wp = sys.modules.get("warp")
    try:
        if wp is not None:
            return str(wp.get_device(f"cuda:{index}").name)
    except Exception:
        pass
    return None


def provenance(device: str) -> dict:
    """:func:`versions` plus the device a result was computed on.

    Args:
        device: the resolved device name, e.g. ``"cpu"`` or ``"cuda:0"`` (see
            :func:`softsim.device.resolve_device`).

    Returns:
        ``versions()`` with ``"device"`` (the name given) and ``"device_name"``: for a CUDA device the
        card's name (e.g. "NVIDIA H100 80GB HBM3") as torch, else Warp, reports it when the process has
        imported one of them; ``None`` for the CPU or when neither can tell.
    """
    device = str(device)
    return {**versions(), "device": device, "device_name": _card_name(device) if device.startswith("cuda") else None}
