"""What one episode of a dataset store is: its arrays and metadata as read back (:class:`Episode`), the checks
an episode passes before it is written (:func:`check_episode`), and the codecs of the store's attributes and
commit records (specs as JSON, CRC-32 checksums). The store itself, its layout and its atomic appends are
:mod:`softsim.datasets`.
"""

from __future__ import annotations

import math
import zlib
from dataclasses import dataclass, field

import numpy as np

from softsim.params import check_positive, check_scalar
from softsim.spec import Spec

__all__ = ["CRC_NAMES", "SOURCES", "DatasetError", "Episode", "check_episode", "check_provenance"]

SOURCES = ("sim", "real")
"""Where an episode comes from: the simulator or a physical robot (through a bridge)."""

CRC_NAMES = ("obs", "act", "t")
"""The arrays under ``data/`` that every commit record's checksums cover."""


class DatasetError(ValueError):
    """A store that cannot be used: missing, of another schema version or layout, or corrupt."""


@dataclass(frozen=True, kw_only=True)
class Episode:
    """One trajectory read back from a store.

    Attributes:
        index: position of the episode in the store it was read from.
        obs: observations, shape (T, obs_dim), in the units of the store's observation spec.
        act: actions, shape (T, act_dim); ``act[k]`` is applied from ``t[k]`` to ``t[k + 1]``.
        t: time since the start of the episode [s], shape (T,).
        source: ``"sim"`` or ``"real"``.
        robot: robot name, equal to the store's.
        dt: control period [s].
        parameters: physical parameters of this episode (domain randomisation draws), name -> value.
        seed: seed that produced the episode, or ``None`` (recordings of a real robot).
        software_version: ``softsim.__version__`` of the writer.
        provenance: where a recorded episode comes from (bridge, device, firmware, link statistics,
            dropped frames), plain JSON values; empty for simulated episodes.
    """

    index: int
    obs: np.ndarray = field(repr=False)
    act: np.ndarray = field(repr=False)
    t: np.ndarray = field(repr=False)
    source: str
    robot: str
    dt: float
    parameters: dict[str, float] = field(default_factory=dict)
    seed: int | None = None
    software_version: str = ""
    provenance: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.t.shape[0])


def spec_to_json(spec: Spec) -> dict:
    """A spec as JSON values."""

    # JSON has no infinity: unbounded components are stored as the strings "inf" / "-inf".
    def enc(values):
        return [float(v) if math.isfinite(v) else str(float(v)) for v in values]

    return {
        "names": list(spec.names),
        "units": list(spec.units),
        "low": enc(spec.low),
        "high": enc(spec.high),
    }


def spec_from_json(d, what: str) -> Spec:
    """The spec of :func:`spec_to_json`'s JSON; :class:`DatasetError` naming ``what`` if it is unreadable."""
    try:
        return Spec(
            names=tuple(str(n) for n in d["names"]),
            units=tuple(str(u) for u in d["units"]),
            low=tuple(float(v) for v in d["low"]),
            high=tuple(float(v) for v in d["high"]),
        )
    except (KeyError, TypeError, ValueError) as err:
        raise DatasetError(f"{what} in the store's attributes is unreadable: {err}") from None


def crc32_of(rows: np.ndarray) -> int:
    """CRC-32 of an array's bytes as stored: C order, little-endian, in the array's own dtype."""
    return zlib.crc32(np.ascontiguousarray(rows, dtype=rows.dtype.newbyteorder("<")))


def valid_crc(crc) -> bool:
    """Whether ``crc`` is a commit record's checksums: one unsigned 32-bit int per name of :data:`CRC_NAMES`."""
    return (
        isinstance(crc, dict)
        and crc.keys() == set(CRC_NAMES)
        and all(isinstance(v, int) and not isinstance(v, bool) and 0 <= v < 2**32 for v in crc.values())
    )


def one_line(err: BaseException) -> str:
    """An exception as one line: its type and message."""
    return " ".join(f"{type(err).__name__}: {err}".split())


def check_provenance(provenance) -> dict:
    """``provenance`` as a plain JSON object (str keys; str, bool, int, finite float, None, lists and objects of
    them), or a ValueError naming what is not."""
    import json

    if provenance is None:
        return {}
    if not isinstance(provenance, dict) or not all(isinstance(k, str) for k in provenance):
        raise ValueError(f"provenance must be a dict with str keys, got {type(provenance).__name__}")
    try:
        text = json.dumps(provenance, allow_nan=False, sort_keys=True)
    except (TypeError, ValueError) as err:
        raise ValueError(f"provenance must hold plain JSON values (finite numbers): {err}") from None
    return json.loads(text)


def check_episode(store, obs, act, t, source, dt, parameters, seed, software_version=None, provenance=None) -> dict:
    """Validate one episode for ``store`` (its specs and robot) and return ``{"arrays": (obs, act, t), "meta":
    record}`` (the commit record without ``end``).

    Raises:
        ValueError: naming what is wrong (shapes, times, source, dt, parameters, seed, or a value outside the
            store's specs).
    """
    obs = store.obs_spec.check(obs, "obs")
    act = store.act_spec.check(act, "act")
    t = np.asarray(t, dtype=np.float64)
    if obs.ndim != 2 or act.ndim != 2 or t.ndim != 1:
        raise ValueError(
            f"obs, act, t must have shapes (T, obs_dim), (T, act_dim), (T,); got {obs.shape}, {act.shape}, {t.shape}"
        )
    n = t.shape[0]
    if n < 1 or obs.shape[0] != n or act.shape[0] != n:
        raise ValueError(
            f"obs, act and t must have the same number T >= 1 of rows; got {obs.shape[0]}, {act.shape[0]}, {n}"
        )
    if not np.isfinite(t).all() or (np.diff(t) <= 0).any():
        raise ValueError("t must be finite and strictly increasing [s]")
    if source not in SOURCES:
        raise ValueError(f"source must be one of {SOURCES}, got {source!r}")
    dt_f = check_positive("dt", dt, "s")
    params = {str(name): check_scalar(f"parameters[{name!r}]", value, "") for name, value in dict(parameters).items()}
    if seed is not None:
        if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
            raise ValueError(f"seed must be a non-negative integer or None, got {seed!r}")
        seed = int(seed)
    if software_version is None:
        from softsim import __version__ as software_version

    meta = {
        "source": source,
        "robot": store.robot,
        "dt": dt_f,
        "parameters": params,
        "seed": seed,
        "software_version": str(software_version),
    }
    provenance = check_provenance(provenance)
    if provenance:
        meta["provenance"] = provenance
    return {"arrays": (obs, act, t), "meta": meta}
