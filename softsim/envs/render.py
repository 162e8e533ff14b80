"""Drawing helpers of the envs: rerun logging of the planar robots and small matplotlib pieces.

rerun is imported only when a recording opens (``render_mode="rerun"``); the arm logs through
:class:`softsim.viz.ArmRecorder`, the fish and the cockroach, which move in a plane, through
:class:`PlanarRecorder` (their plane is z = 0 of the recording).
"""

from __future__ import annotations

import uuid
from pathlib import Path

import numpy as np


def rerun_module():
    """Import rerun, or raise a one-line error naming the extra that installs it."""
    try:
        import rerun as rr
    except ModuleNotFoundError as err:  # pragma: no cover - depends on the installation
        raise ModuleNotFoundError(
            "render_mode='rerun' needs rerun-sdk: pip install 'softsim[viz]'", name=err.name
        ) from None
    return rr


def _xyz(xy) -> np.ndarray:
    """Planar points (..., 2) [m] as points (..., 3) in the plane z = 0, float32 for rerun."""
    xy = np.asarray(xy, dtype=np.float32)
    return np.concatenate([xy, np.zeros((*xy.shape[:-1], 1), dtype=np.float32)], axis=-1)


class PlanarRecorder:
    """A rerun recording (``.rrd``) of one planar robot: lines, points, arrows in z = 0 and scalar plots.

    Timelines ``step`` (sequence) and ``sim_time`` (duration) are set per frame with :meth:`set_time`.

    Args:
        path: output file.
        app_id: rerun application id.
    """

    def __init__(self, path: str | Path, *, app_id: str):
        rr = rerun_module()
        import rerun.blueprint as rrb

        self._rr = rr
        self.path = Path(path)
        self.rec = rr.RecordingStream(app_id, recording_id=str(uuid.uuid4()))
        blueprint = rrb.Blueprint(
            rrb.Horizontal(
                rrb.Spatial3DView(name="Top view", origin="/world"),
                rrb.TimeSeriesView(name="Task", origin="/plots"),
                column_shares=[3, 2],
            ),
            collapse_panels=True,
        )
        self.rec.save(self.path, default_blueprint=blueprint)
        self.rec.set_log_time_enabled(False)
        self.rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)

    def set_time(self, frame: int, time: float) -> None:
        """Set the timelines of the next logs: ``step`` = ``frame``, ``sim_time`` = ``time`` [s]."""
        self.rec.set_time("step", sequence=int(frame))
        self.rec.set_time("sim_time", duration=float(time))

    def lines(self, entity: str, strips, *, color, radius: float, static: bool = False) -> None:
        """Log polylines, each (n, 2) [m], under ``world/<entity>``."""
        self.rec.log(
            f"world/{entity}",
            self._rr.LineStrips3D([_xyz(s) for s in strips], radii=radius, colors=[color]),
            static=static,
        )

    def points(self, entity: str, xy, *, color, radius: float) -> None:
        """Log points (n, 2) [m] under ``world/<entity>``."""
        self.rec.log(f"world/{entity}", self._rr.Points3D(_xyz(np.atleast_2d(xy)), radii=radius, colors=[color]))

    def arrow(self, entity: str, origin, vector, *, color) -> None:
        """Log one arrow from ``origin`` (2,) along ``vector`` (2,) [m] under ``world/<entity>``."""
        self.rec.log(
            f"world/{entity}",
            self._rr.Arrows3D(origins=[_xyz(origin)], vectors=[_xyz(vector)], colors=[color]),
        )

    def scalars(self, name: str, values) -> None:
        """Log values of the ``plots/<name>`` series at the current time."""
        self.rec.log(f"plots/{name}", self._rr.Scalars(np.atleast_1d(np.asarray(values, dtype=np.float64))))

    def close(self) -> None:
        """Flush and close the file."""
        self.rec.flush()
        self._rr.disconnect(recording=self.rec)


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
