"""Drawing helpers of the envs: small matplotlib pieces, and the recorders of softsim.viz.

rerun is imported only when a recording opens (``render_mode="rerun"``), by :mod:`softsim.viz`: the arm logs
through :class:`softsim.viz.ArmRecorder`, the fish and the cockroach, which move in a plane, through
:class:`softsim.viz.PlanarRecorder` (their plane is z = 0 of the recording).
"""

from __future__ import annotations

import numpy as np

from softsim.viz import PlanarRecorder

__all__ = ["PlanarRecorder", "circle", "finish_axes"]


def circle(ax, centre, radius: float, **style) -> None:
    """Draw a circle of ``radius`` [m] around ``centre`` (2,) on a matplotlib axes."""
    angle = np.linspace(0.0, 2.0 * np.pi, 65)
    ax.plot(centre[0] + radius * np.cos(angle), centre[1] + radius * np.sin(angle), **style)


def finish_axes(ax, title: str) -> None:
    """Equal scale, metre labels and a title: the common frame of every top view."""
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(title, fontsize=9)
    ax.tick_params(labelsize=7)
