"""Rerun recordings of rollouts (rerun-sdk 0.41; install with ``pip install 'softsim[viz]'``).

Only this module imports rerun, and only when a recorder is created, so ``import softsim`` stays light.
"""

from __future__ import annotations

import uuid
from pathlib import Path

import numpy as np


def _rerun():
    try:
        import rerun as rr
        import rerun.blueprint as rrb
    except ModuleNotFoundError as err:  # pragma: no cover - depends on the installation
        raise ModuleNotFoundError(
            "writing a rerun recording needs rerun-sdk: pip install 'softsim[viz]'", name=err.name
        ) from err
    return rr, rrb


class _Recording:
    """A rerun recording (``.rrd``) with a 3-D view of ``/world`` beside the ``side`` views, timelines ``step``
    and ``sim_time``; use as a context manager, or call :meth:`close` to write the footer."""

    def __init__(self, path: str | Path, *, app_id: str, side):
        rr, rrb = _rerun()
        self._rr = rr
        self.path = Path(path)
        self.rec = rr.RecordingStream(app_id, recording_id=str(uuid.uuid4()))
        blueprint = rrb.Blueprint(
            rrb.Horizontal(rrb.Spatial3DView(name=self.view_name, origin="/world"), side(rrb), column_shares=[3, 2]),
            collapse_panels=True,
        )
        self.rec.save(self.path, default_blueprint=blueprint)
        self.rec.set_log_time_enabled(False)
        self.rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)

    view_name = "World"

    def set_time(self, frame: int, time: float) -> None:
        """Set the timelines of the next logs: ``step`` = ``frame``, ``sim_time`` = ``time`` [s]."""
        self.rec.set_time("step", sequence=int(frame))
        self.rec.set_time("sim_time", duration=float(time))

    def log_static(self, entity: str, archetype) -> None:
        """Log something that does not change (a reference path, a safety tube)."""
        self.rec.log(entity, archetype, static=True)

    def log_points(self, entity: str, points, *, radius: float, color) -> None:
        """Log points (n, 3) [m] under ``world/<entity>``."""
        pts = np.atleast_2d(np.asarray(points, dtype=np.float32))
        self.rec.log(f"world/{entity}", self._rr.Points3D(pts, radii=radius, colors=[color]))

    def log_scalars(self, name: str, values) -> None:
        """Log values of a ``/plots/<name>`` series at the current time."""
        self.rec.log(f"plots/{name}", self._rr.Scalars(np.atleast_1d(np.asarray(values, dtype=np.float64))))

    def close(self) -> None:
        self.rec.flush()
        self._rr.disconnect(recording=self.rec)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class ArmRecorder(_Recording):
    """Writes an arm rollout to an ``.rrd`` file: rod centreline and nodes, tip trace, tensions, tip position.

    Args:
        path: output file.
        app_id: rerun application id.
        series: names of extra scalar plots to style, ``{entity: [series names]}`` under ``/plots``.

    Use as a context manager, or call :meth:`close` to write the footer.
    """

    view_name = "Arm"

    def __init__(self, path: str | Path, *, app_id: str = "softsim_arm", series: dict | None = None):
        def side(rrb):
            return rrb.Vertical(
                rrb.TimeSeriesView(name="Tip position", origin="/plots/tip"),
                rrb.TimeSeriesView(name="Tendon tension", origin="/plots/tension"),
                *(rrb.TimeSeriesView(name=name, origin=f"/plots/{name}") for name in (series or {})),
            )

        super().__init__(path, app_id=app_id, side=side)
        rr = self._rr
        self.rec.log("plots/tip", rr.SeriesLines(names=["x [m]", "y [m]", "z [m]"]), static=True)
        self.rec.log("plots/tension", rr.SeriesLines(names=[f"tendon {k} [N]" for k in range(4)]), static=True)
        for name, names in (series or {}).items():
            self.rec.log(f"plots/{name}", rr.SeriesLines(names=list(names)), static=True)
        self._trace: list[np.ndarray] = []

    def log_arm(self, step: int, time: float, nodes: np.ndarray, tension: np.ndarray | None = None) -> None:
        """Log one frame of one arm: nodes (node_count, 3) [m], tendon tensions (4,) [N]."""
        rr = self._rr
        self.set_time(step, time)
        nodes = np.asarray(nodes, dtype=np.float32)
        self.rec.log("world/arm/rod", rr.LineStrips3D([nodes], radii=0.004, colors=[[220, 220, 220]]))
        self.rec.log("world/arm/nodes", rr.Points3D(nodes, radii=0.003))
        self._trace.append(nodes[-1])
        self.rec.log(
            "world/arm/tip_trace", rr.LineStrips3D([np.array(self._trace)], radii=0.0015, colors=[[255, 140, 0]])
        )
        self.rec.log("plots/tip", rr.Scalars(nodes[-1].astype(np.float64)))
        if tension is not None:
            self.rec.log("plots/tension", rr.Scalars(np.asarray(tension, dtype=np.float64)))


def _xyz(xy) -> np.ndarray:
    """Planar points (..., 2) [m] as points (..., 3) in the plane z = 0, float32 for rerun."""
    xy = np.asarray(xy, dtype=np.float32)
    return np.concatenate([xy, np.zeros((*xy.shape[:-1], 1), dtype=np.float32)], axis=-1)


class PlanarRecorder(_Recording):
    """A recording of one planar robot (the fish, the cockroach): lines, points and arrows in z = 0 and
    scalar plots under ``/plots``."""

    view_name = "Top view"

    def __init__(self, path: str | Path, *, app_id: str):
        super().__init__(path, app_id=app_id, side=lambda rrb: rrb.TimeSeriesView(name="Task", origin="/plots"))

    def lines(self, entity: str, strips, *, color, radius: float, static: bool = False) -> None:
        """Log polylines, each (n, 2) [m], under ``world/<entity>``."""
        self.rec.log(
            f"world/{entity}",
            self._rr.LineStrips3D([_xyz(s) for s in strips], radii=radius, colors=[color]),
            static=static,
        )

    def points(self, entity: str, xy, *, color, radius: float) -> None:
        """Log points (n, 2) [m] under ``world/<entity>``."""
        self.log_points(entity, _xyz(np.atleast_2d(xy)), radius=radius, color=color)

    def arrow(self, entity: str, origin, vector, *, color) -> None:
        """Log one arrow from ``origin`` (2,) along ``vector`` (2,) [m] under ``world/<entity>``."""
        self.rec.log(
            f"world/{entity}",
            self._rr.Arrows3D(origins=[_xyz(origin)], vectors=[_xyz(vector)], colors=[color]),
        )

    def scalars(self, name: str, values) -> None:
        """:meth:`log_scalars`."""
        self.log_scalars(name, values)
