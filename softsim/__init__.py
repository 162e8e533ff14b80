"""softsim: batched soft-robot simulators in NVIDIA Warp.

``import softsim`` stays light: it imports numpy only. Warp is initialised on first use through
:func:`softsim.device.resolve_device`; torch and rerun are imported only by the modules that need
them.
"""

from softsim.device import resolve_device
from softsim.spec import Spec

__version__ = "0.1.3"

__all__ = ["Spec", "__version__", "resolve_device"]
