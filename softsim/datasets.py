"""The on-disk trajectory store shared by data generation, recording of real sessions and training.

A store is a zarr 3 group in a local directory::

    STORE/
      zarr.json              root attributes: schema version, robot, observation and action specs
      data/obs               (T_total, obs_dim)  observations, episodes one after another
      data/act               (T_total, act_dim)  actions; act[k] is applied from t[k] to t[k + 1]
      data/t                 (T_total,)          time since the start of the episode [s]
      meta/episode_ends      (episode_count,)    exclusive end row of each episode in data/*
      meta/index.json        the commit record: per-episode end row, metadata and checksums

Row ``k`` of an episode holds the observation measured at ``t[k]`` and the action applied right after it,
so the transitions are ``(obs[k], act[k]) -> obs[k + 1]`` for ``k < T - 1``.

Appending is atomic per call. The arrays are written first (each zarr chunk and metadata file is itself
replaced atomically by zarr's local store), then ``meta/episode_ends``, and last ``meta/index.json`` is
written to a temporary file and moved over the old one with ``os.replace``. The index is the only
authority on what is committed: rows or ``episode_ends`` entries past the last committed episode are
left-overs of an interrupted append, ignored by readers and overwritten by the next append. A writer
killed at any point (SIGKILL included) therefore leaves a store that opens and holds every episode whose
append returned. Durability across a power loss or an OS crash is not claimed (nothing is fsync'ed).
One writer at a time; readers may open the store while it is written and see the episodes committed
when they opened it.

Integrity. zarr reads a chunk file that is missing as its fill value (zeros), so a deleted chunk would
silently become zero observations. Two checks stand in the way. On open, every chunk file that the
committed rows need must exist under ``data/`` and ``meta/episode_ends`` (rows past the commit are not
checked); appends write every chunk, all-zero ones included, so a missing one is always damage. And the
commit record of each episode holds ``crc32``, the ``zlib.crc32`` of the C-ordered little-endian bytes of
its ``obs``, ``act`` and ``t`` rows in the storage dtype, checked whenever those rows are read. A chunk
that is missing, cannot be decoded or holds other values raises :class:`DatasetError`. Records written
before checksums existed have no ``crc32``; they still read, guarded by the chunk check alone.
"""

from __future__ import annotations

import bisect
import itertools
import json
import os
import uuid
from collections.abc import Iterable, Iterator, Mapping, Sequence
from pathlib import Path

import numpy as np

from softsim.dataset_records import (
    CRC_NAMES,
    SOURCES,
    DatasetError,
    Episode,
    check_episode,
    crc32_of,
    one_line,
    spec_from_json,
    spec_to_json,
    valid_crc,
)
from softsim.spec import Spec

SCHEMA_VERSION = 1
"""Version of the layout above; a store of another version is refused on open."""

_ROOT_KEY = "softsim_dataset"
_INDEX_NAME = "index.json"
_RECORD_KEYS = frozenset({"end", "source", "robot", "dt", "parameters", "seed", "software_version"})
_CRC_KEY = "crc32"  # optional record key (absent in stores written before it): array name -> CRC-32
_DATA = tuple(f"data/{name}" for name in CRC_NAMES)
_CHUNK_ROWS = 4096  # rows per chunk: 4096 x 16 float32 = 256 KiB, a good size for local disks


def _chunk_shape(arr, path: Path, name: str) -> tuple[int, ...]:
    # The chunk grid of the array's metadata: with sharding, this is the shard shape, which is what a
    # chunk key names (and what a file holds).
    shape = getattr(arr.metadata.chunk_grid, "chunk_shape", None)
    if shape is None:
        raise DatasetError(f"{path}: {name} has an irregular chunk grid; layout broken")
    return tuple(int(c) for c in shape)


def _chunk_coords(shape: tuple[int, ...], chunks: tuple[int, ...], lo: int, hi: int) -> Iterator[tuple[int, ...]]:
    """Grid coordinates of the chunks holding rows ``lo`` to ``hi - 1`` (every column) of an array."""
    if hi <= lo:
        return iter(())
    ranges = [range(lo // chunks[0], (hi - 1) // chunks[0] + 1)]
    ranges += [range(-(-n // c)) for n, c in zip(shape[1:], chunks[1:], strict=True)]
    return itertools.product(*ranges)


class DatasetStore:
    """A directory of episodes in the layout of this module; open one with :meth:`open` or :meth:`create`.

    Attributes:
        path: the store's directory.
        robot: robot name shared by every episode.
        obs_spec: observation spec (names, units, bounds) the episodes were checked against.
        act_spec: action spec.
    """

    def __init__(self, group, path: Path, robot: str, obs_spec: Spec, act_spec: Spec, records: list[dict]):
        # Use create() or open(); this constructor trusts its arguments.
        self._group = group
        self.path = path
        self.robot = robot
        self.obs_spec = obs_spec
        self.act_spec = act_spec
        self._records = records

    # ------------------------------------------------------------------ opening

    @classmethod
    def create(cls, path, *, robot: str, obs_spec: Spec, act_spec: Spec, dtype="float32") -> DatasetStore:
        """Create an empty store at ``path`` (a directory that must not exist yet).

        Args:
            path: directory to create.
            robot: robot name, e.g. ``"arm"``.
            obs_spec: observation spec; saved in the store and used to check every appended episode.
            act_spec: action spec.
            dtype: storage type of observations and actions, ``"float32"`` (default) or ``"float64"``.

        Raises:
            FileExistsError: if ``path`` exists.
            ValueError: on an empty robot name, a non-Spec spec or an unknown dtype.
        """
        import zarr

        path = Path(path)
        if path.exists():
            raise FileExistsError(f"{path} exists; open it with DatasetStore.open or choose another path")
        if not isinstance(robot, str) or not robot:
            raise ValueError(f"robot must be a non-empty string, got {robot!r}")
        for name, spec in (("obs_spec", obs_spec), ("act_spec", act_spec)):
            if not isinstance(spec, Spec):
                raise ValueError(f"{name} must be a softsim.spec.Spec, got {type(spec).__name__}")
        if np.dtype(dtype) not in (np.float32, np.float64):
            raise ValueError(f"dtype must be float32 or float64, got {dtype!r}")
        from softsim import __version__

        root = zarr.open_group(str(path), mode="w-")
        data, meta = root.create_group("data"), root.create_group("meta")
        for name, dim in (("obs", obs_spec.dim), ("act", act_spec.dim)):
            data.create_array(name, shape=(0, dim), chunks=(_CHUNK_ROWS, dim), dtype=dtype)
        data.create_array("t", shape=(0,), chunks=(_CHUNK_ROWS,), dtype="float64")
        meta.create_array("episode_ends", shape=(0,), chunks=(_CHUNK_ROWS,), dtype="int64")
        store = cls(root, path, robot, obs_spec, act_spec, [])
        store._write_index()
        # The root attributes go last: a directory without them is not a store, so a create() killed
        # half-way leaves something open() refuses rather than something that looks valid.
        root.attrs[_ROOT_KEY] = {
            "schema_version": SCHEMA_VERSION,
            "robot": robot,
            "obs_spec": spec_to_json(obs_spec),
            "act_spec": spec_to_json(act_spec),
            "created_with": __version__,
        }
        return store

    @classmethod
    def open(cls, path, *, mode: str = "r+") -> DatasetStore:
        """Open an existing store and check its layout and commit record.

        Args:
            path: the store's directory.
            mode: ``"r+"`` (read and append, default) or ``"r"`` (read only).

        Raises:
            FileNotFoundError: if ``path`` does not exist.
            DatasetError: if it is not a store of this layout and schema version, or is corrupt.
        """
        import zarr
        from zarr.errors import NodeNotFoundError

        path = Path(path)
        if mode not in ("r", "r+"):
            raise ValueError(f"mode must be 'r' or 'r+', got {mode!r}")
        if not path.exists():
            raise FileNotFoundError(f"no dataset store at {path}")
        try:
            root = zarr.open_group(str(path), mode=mode)
        except NodeNotFoundError:
            raise DatasetError(f"{path} is not a zarr group, so not a softsim dataset store") from None
        except (ValueError, OSError, json.JSONDecodeError) as err:
            raise DatasetError(f"{path}: the store's metadata is corrupt ({err})") from None
        info = root.attrs.get(_ROOT_KEY)
        if not isinstance(info, Mapping):
            raise DatasetError(f"{path} is a zarr group of another layout: no '{_ROOT_KEY}' attributes")
        version = info.get("schema_version")
        if version != SCHEMA_VERSION:
            raise DatasetError(f"{path} has schema version {version!r}; this softsim reads version {SCHEMA_VERSION}")
        robot = info.get("robot")
        if not isinstance(robot, str) or not robot:
            raise DatasetError(f"{path}: robot name missing from the store's attributes")
        obs_spec = spec_from_json(info.get("obs_spec"), "obs_spec")
        act_spec = spec_from_json(info.get("act_spec"), "act_spec")
        try:
            arrays = {name: root[name] for name in ("data/obs", "data/act", "data/t", "meta/episode_ends")}
        except (KeyError, NodeNotFoundError, ValueError, OSError) as err:
            raise DatasetError(f"{path}: layout broken, missing array ({err})") from None
        expected = {
            "data/obs": (2, obs_spec.dim),
            "data/act": (2, act_spec.dim),
            "data/t": (1, None),
            "meta/episode_ends": (1, None),
        }
        for name, (ndim, dim) in expected.items():
            shape = arrays[name].shape
            if len(shape) != ndim or (dim is not None and shape[1] != dim):
                raise DatasetError(
                    f"{path}: {name} has shape {shape}, expected {ndim} axes"
                    + (f" with last axis {dim}" if dim is not None else "")
                )
        records = cls._read_index(path)
        ends = np.array([r["end"] for r in records], dtype=np.int64)
        if (np.diff(np.concatenate([[0], ends])) < 1).any():
            raise DatasetError(f"{path}: corrupt index, episode ends are not strictly increasing")
        total = int(ends[-1]) if len(ends) else 0
        for name in ("data/obs", "data/act", "data/t"):
            if arrays[name].shape[0] < total:
                raise DatasetError(
                    f"{path}: {name} holds {arrays[name].shape[0]} rows, the index commits "
                    f"{total}; the store is corrupt"
                )
        for r in records:
            if r.get("robot") != robot or r.get("source") not in SOURCES:
                raise DatasetError(f"{path}: corrupt episode record {r}")
            if _CRC_KEY in r and not valid_crc(r[_CRC_KEY]):
                raise DatasetError(f"{path}: corrupt checksums in episode record {r}")
        store = cls(root, path, robot, obs_spec, act_spec, records)
        store._check_chunks()
        stored_ends = np.asarray(store._read("meta/episode_ends", 0, len(ends)), dtype=np.int64)
        if stored_ends.shape != ends.shape or (stored_ends != ends).any():
            raise DatasetError(f"{path}: meta/episode_ends disagrees with {_INDEX_NAME}; the store is corrupt")
        return store

    @staticmethod
    def _read_index(path: Path) -> list[dict]:
        file = path / "meta" / _INDEX_NAME
        try:
            doc = json.loads(file.read_text())
        except FileNotFoundError:
            raise DatasetError(f"{path}: {file.name} is missing; the store is corrupt") from None
        except (OSError, ValueError) as err:
            raise DatasetError(f"{path}: {file.name} is unreadable ({err}); the store is corrupt") from None
        if not isinstance(doc, dict) or doc.get("schema_version") != SCHEMA_VERSION:
            got = doc.get("schema_version") if isinstance(doc, dict) else None
            raise DatasetError(f"{path}: {file.name} has schema version {got!r}, expected {SCHEMA_VERSION}")
        episodes = doc.get("episodes")
        if not isinstance(episodes, list) or not all(
            isinstance(r, dict) and isinstance(r.get("end"), int) and _RECORD_KEYS <= r.keys() for r in episodes
        ):
            raise DatasetError(f"{path}: {file.name} has no valid episode list; the store is corrupt")
        return episodes

    def _write_index(self) -> None:
        meta_dir = self.path / "meta"
        doc = {"schema_version": SCHEMA_VERSION, "episodes": self._records}
        tmp = meta_dir / f".{_INDEX_NAME}.{os.getpid()}.{uuid.uuid4().hex}.partial"
        # os.open with 0o666 lets the umask decide the permissions, as for zarr's own files.
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
        try:
            with os.fdopen(fd, "w") as f:
                json.dump(doc, f, separators=(",", ":"), allow_nan=False)
            os.replace(tmp, meta_dir / _INDEX_NAME)  # the commit point
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise

    def _committed(self, name: str) -> int:
        """Committed rows of array ``name``: data rows, or entries of ``meta/episode_ends``."""
        return len(self._records) if name == "meta/episode_ends" else self._total_rows

    def _chunk_label(self, name: str, arr, chunks: tuple[int, ...], coords: tuple[int, ...]) -> str:
        """E.g. ``data/obs chunk c/1/0 (rows 4096 to 5029, episodes 1 to 3)``, for error messages."""
        lo = coords[0] * chunks[0]
        hi = min(lo + chunks[0], self._committed(name))
        if name == "meta/episode_ends":
            first, last = lo, hi - 1  # entry k is the end of episode k
        else:
            ends = [r["end"] for r in self._records]
            first, last = bisect.bisect_right(ends, lo), bisect.bisect_right(ends, hi - 1)
        episodes = f"episode {first}" if first == last else f"episodes {first} to {last}"
        return f"{name} chunk {arr.metadata.encode_chunk_key(coords)} (rows {lo} to {hi - 1}, {episodes})"

    def _check_chunks(self) -> None:
        """Check that the file of every chunk holding committed rows exists; chunks past the commit are not.

        Raises:
            DatasetError: naming the array and the first missing chunk.
        """
        for name in (*_DATA, "meta/episode_ends"):
            arr = self._group[name]
            chunks = _chunk_shape(arr, self.path, name)
            for coords in _chunk_coords(arr.shape, chunks, 0, self._committed(name)):
                if not (self.path / name / arr.metadata.encode_chunk_key(coords)).is_file():
                    raise DatasetError(
                        f"{self.path}: {self._chunk_label(name, arr, chunks, coords)} is missing; the store is corrupt"
                    )

    def _read(self, name: str, lo: int, hi: int) -> np.ndarray:
        """Rows ``lo`` to ``hi - 1`` of array ``name``.

        Raises:
            DatasetError: if a chunk cannot be decoded (truncated or garbled), naming the first such chunk.
        """
        arr = self._group[name]
        try:
            return arr[lo:hi]
        except Exception as err:  # a truncated or garbled chunk surfaces here, from any codec
            # Read the chunks one at a time to name the first bad one; only on this failure path.
            chunks = _chunk_shape(arr, self.path, name)
            for coords in _chunk_coords(arr.shape, chunks, lo, hi):
                try:
                    arr[tuple(slice(c * n, (c + 1) * n) for c, n in zip(coords, chunks, strict=True))]
                except Exception as chunk_err:
                    label = self._chunk_label(name, arr, chunks, coords)
                    raise DatasetError(
                        f"{self.path}: {label} cannot be decoded ({one_line(chunk_err)}); the store is corrupt"
                    ) from chunk_err
            raise DatasetError(
                f"{self.path}: {name} rows {lo} to {hi - 1} cannot be read ({one_line(err)}); the store is corrupt"
            ) from err

    # ------------------------------------------------------------------ writing

    def append_episode(
        self,
        obs,
        act,
        t,
        *,
        source: str,
        dt: float,
        parameters: Mapping[str, float],
        seed: int | None,
        provenance: dict | None = None,
    ) -> int:
        """Append one episode atomically and return its index.

        Args:
            obs: observations (T, obs_dim), each inside the store's observation spec.
            act: actions (T, act_dim), each inside the action spec; ``act[k]`` follows ``obs[k]``.
            t: time since the episode start [s] (T,), strictly increasing.
            source: ``"sim"`` or ``"real"``.
            dt: control period [s], > 0.
            parameters: physical parameters of the episode, name -> finite float.
            seed: seed that produced the episode, or ``None``.
            provenance: where a recorded episode comes from (plain JSON values, kept in its commit record
                and returned by :meth:`metadata` and as :attr:`Episode.provenance`); None: nothing.

        Raises:
            ValueError: on a wrong shape, a value outside its spec, NaN, a bad source, dt, seed or provenance.
        """
        return self.append_episodes(
            [dict(obs=obs, act=act, t=t, source=source, dt=dt, parameters=parameters, seed=seed, provenance=provenance)]
        )[0]

    def append_episodes(self, episodes: Sequence[Mapping]) -> list[int]:
        """Append several episodes in one atomic commit (all or none), and return their indices.

        Each item holds the arguments of :meth:`append_episode` by name (``obs``, ``act``, ``t``,
        ``source``, ``dt``, ``parameters``, ``seed``; optionally ``software_version``, which defaults to
        this softsim's and is given when copying episodes between stores, and ``provenance``). One commit
        rewrites the index once, so a batch is cheaper than the same episodes appended one by one.
        """
        if self._group.read_only:
            raise DatasetError(f"{self.path} was opened read-only")
        checked = [
            check_episode(
                self,
                e["obs"],
                e["act"],
                e["t"],
                e["source"],
                e["dt"],
                e["parameters"],
                e["seed"],
                e.get("software_version"),
                e.get("provenance"),
            )
            for e in episodes
        ]
        if not checked:
            return []
        import zarr

        start = self._total_rows
        lengths = [c["arrays"][2].shape[0] for c in checked]
        ends = start + np.cumsum(lengths)
        stop = int(ends[-1])
        n = len(self._records)
        # By default zarr does not write a chunk equal to the fill value everywhere (and deletes the old
        # file); open() requires every committed chunk, so all-zero chunks are written too. The setting is
        # taken when an array is looked up; zarr.config is process-wide, so the block holds this append's
        # own lookups and writes only.
        with zarr.config.set({"array.write_empty_chunks": True}):
            data = [self._group[name] for name in _DATA]
            # Cast to the storage dtypes here, so that the checksums cover exactly the bytes zarr stores.
            stored = [
                [np.ascontiguousarray(x, dtype=arr.dtype) for x, arr in zip(c["arrays"], data, strict=True)]
                for c in checked
            ]
            for k, arr in enumerate(data):
                arr.resize((stop, *arr.shape[1:]))
                arr[start:stop] = np.concatenate([s[k] for s in stored], axis=0)
            ends_arr = self._group["meta/episode_ends"]
            ends_arr.resize((n + len(checked),))
            ends_arr[n:] = ends
        records = self._records + [
            {"end": int(e), **c["meta"], _CRC_KEY: {name: crc32_of(x) for name, x in zip(CRC_NAMES, s, strict=True)}}
            for e, c, s in zip(ends, checked, stored, strict=True)
        ]
        old, self._records = self._records, records
        try:
            self._write_index()
        except BaseException:
            self._records = old
            raise
        return list(range(n, len(records)))

    @classmethod
    def merge(cls, paths: Iterable, out) -> DatasetStore:
        """Write a new store at ``out`` holding the episodes of ``paths`` in order, metadata kept.

        Raises:
            DatasetError: if the stores disagree on robot or specs.
            FileExistsError: if ``out`` exists.
        """
        sources = [s if isinstance(s, DatasetStore | DatasetView) else cls.open(s, mode="r") for s in paths]
        if not sources:
            raise ValueError("merge needs at least one store")
        first = sources[0]
        for s in sources[1:]:
            if (s.robot, s.obs_spec, s.act_spec) != (first.robot, first.obs_spec, first.act_spec):
                raise DatasetError(
                    f"cannot merge {s.path} (robot {s.robot!r}) into a store of {first.path} "
                    f"(robot {first.robot!r}): robot or observation/action specs differ"
                )
        merged = cls.create(
            out,
            robot=first.robot,
            obs_spec=first.obs_spec,
            act_spec=first.act_spec,
            dtype=first._storage_dtype,
        )
        for s in sources:
            merged._copy_from(s.episodes())
        return merged

    def filter(self, source: str, *, out=None) -> DatasetView | DatasetStore:
        """The episodes of one source: a read-only view, or, with ``out``, a new store written there."""
        if source not in SOURCES:
            raise ValueError(f"source must be one of {SOURCES}, got {source!r}")
        view = DatasetView(self, [i for i, r in enumerate(self._records) if r["source"] == source])
        if out is None:
            return view
        new = DatasetStore.create(
            out, robot=self.robot, obs_spec=self.obs_spec, act_spec=self.act_spec, dtype=self._storage_dtype
        )
        new._copy_from(view.episodes())
        return new

    def _copy_from(self, episodes: Iterable[Episode], batch: int = 256) -> None:
        # Copies keep every episode's metadata, the writer's software version included.
        pending = []
        for e in episodes:
            pending.append(
                dict(
                    obs=e.obs,
                    act=e.act,
                    t=e.t,
                    source=e.source,
                    dt=e.dt,
                    parameters=e.parameters,
                    seed=e.seed,
                    software_version=e.software_version,
                    provenance=e.provenance,
                )
            )
            if len(pending) == batch:
                self.append_episodes(pending)
                pending = []
        self.append_episodes(pending)

    # ------------------------------------------------------------------ reading

    @property
    def _total_rows(self) -> int:
        return int(self._records[-1]["end"]) if self._records else 0

    @property
    def _storage_dtype(self) -> str:
        return str(self._group["data/obs"].dtype)

    def __len__(self) -> int:
        return len(self._records)

    def metadata(self, i: int) -> dict:
        """Metadata of episode ``i`` without reading its arrays: ``length`` (rows), ``source``, ``robot``,
        ``dt``, ``parameters``, ``seed``, ``software_version``, and ``provenance`` where one was recorded."""
        n = len(self._records)
        if not -n <= i < n:
            raise IndexError(f"episode {i} out of range for a store of {n} episodes")
        i %= n
        a, b = self._bounds(i)
        record = {k: v for k, v in self._records[i].items() if k not in ("end", _CRC_KEY)}
        return {"length": b - a, **record, "parameters": dict(record["parameters"])}

    def __repr__(self) -> str:
        return f"DatasetStore({str(self.path)!r}, robot={self.robot!r}, episodes={len(self)})"

    def _bounds(self, i: int) -> tuple[int, int]:
        return (int(self._records[i - 1]["end"]) if i > 0 else 0), int(self._records[i]["end"])

    def _episode(self, i: int, arrays=None) -> Episode:
        # Every read of an episode's rows comes here (episode, episodes, views, filter, merge), with the
        # rows read now or sliced from ``arrays``, the committed rows read in full by _iter_indices.
        r = self._records[i]
        a, b = self._bounds(i)
        if arrays is None:
            obs, act, t = (self._read(name, a, b) for name in _DATA)
        else:
            obs, act, t = (x[a:b] for x in arrays)
        crc = r.get(_CRC_KEY)
        if crc is not None:  # None: written before checksums; the chunk check on open is all there is
            for name, key, rows in zip(_DATA, CRC_NAMES, (obs, act, t), strict=True):
                got = crc32_of(rows)
                if got != crc[key]:
                    raise DatasetError(
                        f"{self.path}: episode {i}: {name} rows {a} to {b - 1} do not match their checksum "
                        f"(crc32 {got:#010x}, {_INDEX_NAME} records {crc[key]:#010x}); the store is corrupt"
                    )
        return Episode(
            index=i,
            obs=np.array(obs),
            act=np.array(act),
            t=np.array(t),
            source=r["source"],
            robot=r["robot"],
            dt=float(r["dt"]),
            parameters=dict(r["parameters"]),
            seed=r["seed"],
            software_version=r["software_version"],
            provenance=dict(r.get("provenance", {})),
        )

    def episode(self, i: int) -> Episode:
        """Read episode ``i`` (negative counts from the end).

        Raises:
            IndexError: if ``i`` is out of range.
            DatasetError: if its chunks cannot be decoded or its rows do not match their checksums.
        """
        n = len(self._records)
        if not -n <= i < n:
            raise IndexError(f"episode {i} out of range for a store of {n} episodes")
        return self._episode(i % n)

    def episodes(self, source: str | None = None) -> Iterator[Episode]:
        """Iterate over the committed episodes, optionally of one source only.

        The committed rows are read once in full, so iterating a whole store costs one read per array.

        Raises:
            DatasetError: before the first episode if a chunk of the rows cannot be decoded; when an episode
                is reached whose rows do not match their checksums (the episodes before it are yielded).
        """
        if source is not None and source not in SOURCES:
            raise ValueError(f"source must be one of {SOURCES} or None, got {source!r}")
        yield from self._iter_indices(
            [i for i, r in enumerate(self._records) if source is None or r["source"] == source]
        )

    def _iter_indices(self, indices: Sequence[int]) -> Iterator[Episode]:
        if not indices:
            return
        stop = self._bounds(max(indices))[1]
        arrays = [self._read(name, 0, stop) for name in _DATA]
        for i in indices:
            yield self._episode(i, arrays)


class DatasetView:
    """A read-only selection of a store's episodes (what :meth:`DatasetStore.filter` returns).

    It reads like a store: ``len``, :meth:`episode`, :meth:`episodes`, ``robot``, ``obs_spec``,
    ``act_spec``; episode ``i`` of the view is episode ``indices[i]`` of the store.
    """

    def __init__(self, store: DatasetStore, indices: Sequence[int]):
        self.store = store
        self.indices = list(indices)
        self.path = store.path
        self.robot = store.robot
        self.obs_spec = store.obs_spec
        self.act_spec = store.act_spec
        self._storage_dtype = store._storage_dtype

    def __len__(self) -> int:
        return len(self.indices)

    def episode(self, i: int) -> Episode:
        """Read episode ``i`` of the view."""
        return self.store.episode(self.indices[i])

    def episodes(self, source: str | None = None) -> Iterator[Episode]:
        """Iterate over the view's episodes, optionally of one source only."""
        keep = [i for i in self.indices if source is None or self.store._records[i]["source"] == source]
        yield from self.store._iter_indices(keep)
