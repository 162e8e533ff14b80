"""What every scene writes: ``metrics.json`` with a schema version, the table it prints, box plots of a
per-period metric, top views of the paths, and the rerun recording of trial 0.

The layout of ``metrics.json`` (schema version :data:`METRICS_SCHEMA`, docs/scenes.md "metrics.json"):
``schema_version``, ``scene``, ``plant``, ``trials``, ``seed``, ``seconds``, the scene's configuration
(dataclasses as dicts), ``model`` (checkpoint, source, SHA-256 and the bound the filter used),
``provenance`` (versions, device), ``paper`` (the paper's figures for the task), ``controllers``
(``{name: {"overall": {...}, "trials": [{...}, ...]}}``), ``wall_s``; a scene adds its own entries.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = ["METRICS_SCHEMA", "Column", "boxplot", "format_table", "log_frames", "top_view", "write_metrics"]

METRICS_SCHEMA = 1
"""Version of ``metrics.json``'s layout; raised when an entry is renamed or its meaning changes."""


def write_metrics(path, report: dict) -> dict:
    """Write ``report`` to ``path`` as JSON with ``schema_version`` first; return what was written."""
    out = {"schema_version": METRICS_SCHEMA, **{k: v for k, v in report.items() if k != "schema_version"}}
    Path(path).write_text(json.dumps(out, indent=1))
    return out


@dataclass(frozen=True)
class Column:
    """One column of :func:`format_table`: a header and how to render a controller's overall metrics."""

    header: str
    key: str
    """The entry of ``overall``; ``"a/b"`` renders two entries as ``a/b`` (e.g. violating trials / trials)."""
    spec: str = ".2f"
    """The format of the value (or of both values, for ``"a/b"``)."""

    def render(self, overall: dict) -> str:
        if "/" in self.key:
            a, b = self.key.split("/")
            text = f"{overall[a]:{self.spec}}/{overall[b]:{self.spec}}"
        else:
            text = f"{overall[self.key]:{self.spec}}"
        return f"{text:>{len(self.header)}}"


def format_table(metrics: dict, columns: list[Column]) -> str:
    """The overall metrics as a fixed-width table: one row per controller, one column per :class:`Column`."""
    width = max(10, *(len(name) for name in metrics))
    head = f"{'controller':<{width}} " + " ".join(c.header for c in columns)
    rows = [head, "-" * len(head)]
    for name, m in metrics.items():
        rows.append(f"{name:<{width}} " + " ".join(c.render(m["overall"]) for c in columns))
    return "\n".join(rows)


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def boxplot(path, data: dict, *, ylabel: str, title: str, minima: dict | None = None, lines=()) -> None:
    """Box plot of a metric over every period of every trial, one box per controller (whiskers: min, max).

    Args:
        path: the PNG to write.
        data: ``{controller: values}`` (any shape; flattened).
        ylabel, title: the axes' labels.
        minima: ``{controller: per-trial values}`` drawn as red triangles beside each box ("trial minimum").
        lines: ``(y, label, style)`` horizontal lines; ``style`` is a dict of matplotlib line arguments.

    The legend lies below the axes, clear of the lines.
    """
    plt = _pyplot()
    names = list(data)
    fig, ax = plt.subplots(figsize=(1.8 + 1.6 * len(names), 4.6), layout="constrained")
    ax.boxplot([np.ravel(data[n]) for n in names], whis=(0, 100), widths=0.5, showfliers=False)
    ax.set_xticks(range(1, len(names) + 1), names)
    for i, n in enumerate((minima or {}).keys()):
        mins = list(minima[n])
        ax.plot(
            np.full(len(mins), names.index(n) + 1.3),
            mins,
            "v",
            color="tab:red",
            ms=4,
            label="trial minimum" if i == 0 else None,
        )
    for y, label, style in lines:
        ax.axhline(y, label=label, **style)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    fig.legend(loc="outside lower center", ncols=2, fontsize=8)
    fig.savefig(path, dpi=120, bbox_inches="tight")  # "tight": a legend wider than a narrow figure stays in
    plt.close(fig)


def top_view(path, paths: dict, *, reference, lim: float, title: str, draw_task=None) -> None:
    """Top view per controller: the task (``draw_task(ax)``), the reference and every trial's path [mm].

    Args:
        path: the PNG to write.
        paths: ``{controller: (W, T, >= 2) positions [m]}``.
        reference: (T, 2) [m], drawn dashed.
        lim: half-width of the view [mm].
        title: the figure's title.
        draw_task: optional ``draw_task(ax)`` drawing the task's geometry (tubes, obstacles) in mm.
    """
    plt = _pyplot()
    names = list(paths)
    ref = np.asarray(reference) * 1e3
    fig, axes = plt.subplots(1, len(names), figsize=(4.4 * len(names), 4.6), squeeze=False)
    for ax, name in zip(axes[0], names, strict=True):
        if draw_task is not None:
            draw_task(ax)
        ax.plot(ref[:, 0], ref[:, 1], "k--", lw=0.8, label="reference", zorder=3)
        tips = np.asarray(paths[name]) * 1e3
        for w in range(tips.shape[0]):
            ax.plot(tips[w, :, 0], tips[w, :, 1], lw=0.6, alpha=0.8)
        ax.set_title(name)
        ax.set_xlim(-lim, lim)
        ax.set_ylim(-lim, lim)
        ax.set_aspect("equal")
        ax.set_xlabel("x [mm]")
    axes[0, 0].set_ylabel("y [mm]")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=120, bbox_inches="tight")  # tight_layout alone left the x labels below the edge
    plt.close(fig)


def log_frames(recorder, frames, dt: float, series: dict) -> None:
    """Log trial 0's rod per period and the scalar series to an :class:`softsim.viz.ArmRecorder`.

    Args:
        frames: per period, (node positions (N + 1, 3), tendon tensions (4,)).
        dt: the control period [s].
        series: ``{name: (T + 1, C) values}``, logged with ``recorder.log_scalars(name, row)`` per period.
    """
    for k, (nodes, tension) in enumerate(frames):
        recorder.log_arm(k, k * dt, nodes, tension)
        for name, values in series.items():
            recorder.log_scalars(name, [float(v) for v in values[k]])
