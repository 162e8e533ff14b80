"""Device choice shared by every simulator, the CLI and the benchmarks.

Order of precedence: an explicit ``device`` argument (``--device`` on the CLI), then the
``SOFTSIM_DEVICE`` environment variable, then ``cuda:0`` when Warp sees a CUDA device, else ``cpu``.
"""

from __future__ import annotations

import os

ENV_VAR = "SOFTSIM_DEVICE"


_initialised = False


def warp():
    """Import and initialise Warp once, quietly, and return the module."""
    global _initialised
    import warp as wp

    if not _initialised:
        wp.config.log_level = 30  # warnings and above: keep CLI output and test logs clean
        wp.init()
        _initialised = True
    return wp


def resolve_device(device: str | None = None) -> str:
    """Return the Warp device name to run on.

    Args:
        device: ``"cpu"``, ``"cuda"`` or ``"cuda:N"``; ``None`` means: ``$SOFTSIM_DEVICE`` if set,
            else the first CUDA device if there is one, else ``"cpu"``.

    Raises:
        ValueError: if the name is not a device Warp knows on this machine.
    """
    wp = warp()
    name = device if device is not None else os.environ.get(ENV_VAR) or None
    if name is None:
        return "cuda:0" if wp.is_cuda_available() else "cpu"
    if name == "cuda":
        name = "cuda:0"
    known = [str(d) for d in wp.get_devices()]
    if name not in known:
        source = "device argument" if device is not None else f"${ENV_VAR}"
        raise ValueError(f"{source} = {name!r} is not available here; known devices: {known}")
    return name
