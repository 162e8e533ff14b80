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


class ArmRecorder:
    """Writes an arm rollout to an ``.rrd`` file: rod centreline and nodes, tip trace, tensions, tip position.

    Args:
        path: output file.
        app_id: rerun application id.
        series: names of extra scalar plots to style, ``{entity: [series names]}`` under ``/plots``.

    Use as a context manager, or call :meth:`close` to write the footer.
    """

    def __init__(self, path: str | Path, *, app_id: str = "softsim_arm", series: dict | None = None):
        rr, rrb = _rerun()
        self._rr = rr
        self.path = Path(path)
        self.rec = rr.RecordingStream(app_id, recording_id=str(uuid.uuid4()))
        blueprint = rrb.Blueprint(
            rrb.Horizontal(
                rrb.Spatial3DView(name="Arm", origin="/world"),
                rrb.Vertical(
                    rrb.TimeSeriesView(name="Tip position", origin="/plots/tip"),
                    rrb.TimeSeriesView(name="Tendon tension", origin="/plots/tension"),
                    *(rrb.TimeSeriesView(name=name, origin=f"/plots/{name}") for name in (series or {})),
                ),
                column_shares=[3, 2],
            ),
            collapse_panels=True,
        )
        self.rec.save(self.path, default_blueprint=blueprint)
        self.rec.set_log_time_enabled(False)
        self.rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        self.rec.log("plots/tip", rr.SeriesLines(names=["x [m]", "y [m]", "z [m]"]), static=True)
        self.rec.log("plots/tension", rr.SeriesLines(names=[f"tendon {k} [N]" for k in range(4)]), static=True)
        for name, names in (series or {}).items():
            self.rec.log(f"plots/{name}", rr.SeriesLines(names=list(names)), static=True)
        self._trace: list[np.ndarray] = []

    def log_static(self, entity: str, archetype) -> None:
        """Log something that does not change (a reference path, a safety tube)."""
        self.rec.log(entity, archetype, static=True)

    def log_arm(self, step: int, time: float, nodes: np.ndarray, tension: np.ndarray | None = None) -> None:
        """Log one frame of one arm: nodes (node_count, 3) [m], tendon tensions (4,) [N]."""
        rr = self._rr
        self.rec.set_time("step", sequence=step)
        self.rec.set_time("sim_time", duration=float(time))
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
