"""Dataset store: round trip, validation, refusals, and atomic appends under faults and SIGKILL."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

import softsim
from softsim.datasets import SCHEMA_VERSION, DatasetError, DatasetStore
from softsim.spec import Spec

OBS = Spec(names=("x", "v"), units=("m", "m/s"), low=(-2.0, -np.inf), high=(2.0, np.inf))
ACT = Spec(names=("f",), units=("N",), low=(-1.0,), high=(1.0,))


def _episode(i: int, rows: int | None = None):
    """Deterministic content of episode i (so a reader can check it without the writer)."""
    rng = np.random.default_rng(i)
    default_rows = int(rng.integers(5, 40))  # drawn always, so the stream does not depend on ``rows``
    rows = default_rows if rows is None else rows
    obs = np.stack([rng.uniform(-2, 2, rows), rng.normal(0, 50, rows)], axis=1)
    act = rng.uniform(-1, 1, (rows, 1))
    t = np.arange(rows) * 0.01
    return obs, act, t


def _append(store: DatasetStore, i: int, source: str = "sim", rows: int | None = None) -> int:
    obs, act, t = _episode(i, rows)
    return store.append_episode(obs, act, t, source=source, dt=0.01, parameters={"mass": 1.0 + i}, seed=i)


def _assert_episode(ep, i: int) -> None:
    obs, act, t = _episode(i, len(ep))
    np.testing.assert_array_equal(ep.obs, obs.astype(np.float32))
    np.testing.assert_array_equal(ep.act, act.astype(np.float32))
    np.testing.assert_array_equal(ep.t, t)
    assert ep.parameters == {"mass": 1.0 + i} and ep.seed == i and ep.dt == 0.01


@pytest.fixture
def store(tmp_path):
    return DatasetStore.create(tmp_path / "s.zarr", robot="toy", obs_spec=OBS, act_spec=ACT)


def test_round_trip_keeps_data_metadata_and_specs(store):
    for i, source in enumerate(("sim", "real", "sim")):
        assert _append(store, i, source) == i
    again = DatasetStore.open(store.path, mode="r")
    assert len(again) == 3 and again.robot == "toy"
    assert again.obs_spec == OBS and again.act_spec == ACT  # infinite bounds survive JSON
    for i in range(3):
        ep = again.episode(i)
        _assert_episode(ep, i)
        assert ep.robot == "toy" and ep.software_version == softsim.__version__ and ep.index == i
    assert [e.source for e in again.episodes()] == ["sim", "real", "sim"]
    assert [e.index for e in again.episodes("sim")] == [0, 2]
    assert again.episode(-1).index == 2
    assert again.metadata(1)["length"] == len(again.episode(1)) and again.metadata(1)["source"] == "real"
    with pytest.raises(IndexError):
        again.episode(3)
    # the documented layout
    root = store.path
    assert (root / "data" / "obs").is_dir() and (root / "meta" / "episode_ends").is_dir()
    import zarr

    ends = zarr.open_group(str(root), mode="r")["meta/episode_ends"][:]
    np.testing.assert_array_equal(ends, np.cumsum([len(e) for e in again.episodes()]))


def test_filter_view_and_copy_and_merge(store, tmp_path):
    for i, source in enumerate(("sim", "real", "real", "sim")):
        _append(store, i, source)
    view = store.filter("real")
    assert len(view) == 2 and [view.episode(k).index for k in range(2)] == [1, 2]
    assert [e.index for e in view.episodes()] == [1, 2]
    copy = store.filter("sim", out=tmp_path / "sim.zarr")
    assert len(copy) == 2 and all(e.source == "sim" for e in copy.episodes())
    _assert_episode(copy.episode(1), 3)

    other = DatasetStore.create(tmp_path / "o.zarr", robot="toy", obs_spec=OBS, act_spec=ACT)
    _append(other, 7, "real")
    merged = DatasetStore.merge([store.path, other.path], tmp_path / "m.zarr")
    assert len(merged) == 5
    _assert_episode(merged.episode(4), 7)
    assert [e.source for e in merged.episodes()] == ["sim", "real", "real", "sim", "real"]

    alien = DatasetStore.create(tmp_path / "a.zarr", robot="fish", obs_spec=OBS, act_spec=ACT)
    with pytest.raises(DatasetError, match="robot"):
        DatasetStore.merge([store.path, alien.path], tmp_path / "bad.zarr")


def test_a_recorded_episodes_provenance_is_kept_through_reopen_copy_and_merge(store, tmp_path):
    obs, act, t = _episode(3)
    where = {"bridge": "ArmBridge", "device_id": 2766209025, "link": {"rtt_mean_s": 0.01}, "dropped": [4, 9]}
    store.append_episode(obs, act, t, source="real", dt=0.01, parameters={}, seed=None, provenance=where)
    _append(store, 4)
    again = DatasetStore.open(store.path, mode="r")
    assert again.metadata(0)["provenance"] == where and "provenance" not in again.metadata(1)
    assert again.episode(0).provenance == where and again.episode(1).provenance == {}
    merged = DatasetStore.merge([store.path], tmp_path / "m.zarr")
    assert merged.episode(0).provenance == where
    for bad, fragment in (({"x": float("nan")}, "finite"), ({"x": object()}, "JSON"), ({1: "a"}, "str keys")):
        with pytest.raises(ValueError, match=fragment):
            store.append_episode(obs, act, t, source="real", dt=0.01, parameters={}, seed=None, provenance=bad)
    assert len(DatasetStore.open(store.path, mode="r")) == 2


def test_merge_keeps_the_writers_software_version(store, tmp_path, monkeypatch):
    monkeypatch.setattr(softsim, "__version__", "0.1.0-old")
    _append(store, 0)
    monkeypatch.undo()
    merged = DatasetStore.merge([store.path], tmp_path / "m.zarr")
    assert merged.episode(0).software_version == "0.1.0-old"


@pytest.mark.parametrize(
    ("change", "match"),
    [
        (lambda o, a, t: (np.where(np.arange(o.size).reshape(o.shape) == 3, np.nan, o), a, t), "obs v"),
        (lambda o, a, t: (o, a * 3.0 + 2.0, t), r"act f = .* outside the allowed range \[-1.0, 1.0\]"),
        (lambda o, a, t: (o[:-1], a, t), "same number"),
        (lambda o, a, t: (o[:, :1], a, t), "last axis 2"),
        (lambda o, a, t: (o, a, t[::-1]), "strictly increasing"),
    ],
)
def test_append_rejects_bad_arrays(store, change, match):
    obs, act, t = change(*_episode(0, 10))
    with pytest.raises(ValueError, match=match):
        store.append_episode(obs, act, t, source="sim", dt=0.01, parameters={}, seed=0)
    assert len(store) == 0


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"source": "lab"}, "source must be one of"),
        ({"dt": 0.0}, r"dt = 0.0 s is outside the allowed range \(0.0"),
        ({"dt": float("nan")}, "dt"),
        ({"parameters": {"mass": float("inf")}}, "parameters\\['mass'\\]"),
        ({"seed": -1}, "seed"),
    ],
)
def test_append_rejects_bad_metadata(store, kwargs, match):
    obs, act, t = _episode(0, 10)
    args = {"source": "sim", "dt": 0.01, "parameters": {"mass": 1.0}, "seed": 0, **kwargs}
    with pytest.raises(ValueError, match=match):
        store.append_episode(obs, act, t, **args)


def test_create_refuses_existing_path_and_read_only_refuses_appends(store):
    with pytest.raises(FileExistsError):
        DatasetStore.create(store.path, robot="toy", obs_spec=OBS, act_spec=ACT)
    ro = DatasetStore.open(store.path, mode="r")
    with pytest.raises(DatasetError, match="read-only"):
        _append(ro, 0)


def _rewrite_json(path: Path, edit) -> None:
    doc = json.loads(path.read_text())
    edit(doc)
    path.write_text(json.dumps(doc))


@pytest.mark.parametrize(
    ("damage", "match"),
    [
        (
            lambda p: _rewrite_json(
                p / "zarr.json", lambda d: d["attributes"]["softsim_dataset"].update(schema_version=SCHEMA_VERSION + 1)
            ),
            "schema version 2",
        ),
        (lambda p: _rewrite_json(p / "zarr.json", lambda d: d["attributes"].clear()), "another layout"),
        (lambda p: (p / "meta" / "index.json").write_bytes(b"\x00garbage{"), "index.json is unreadable"),
        (lambda p: (p / "meta" / "index.json").unlink(), "index.json is missing"),
        (
            lambda p: _rewrite_json(p / "meta" / "index.json", lambda d: d["episodes"][-1].update(end=10**6)),
            "the index commits",
        ),
        (
            lambda p: _rewrite_json(p / "meta" / "index.json", lambda d: d["episodes"].reverse()),
            "not strictly increasing",
        ),
        (lambda p: __import__("shutil").rmtree(p / "data" / "act"), "missing array"),
        (
            lambda p: _rewrite_json(p / "meta" / "index.json", lambda d: d["episodes"][0].update(crc32={"obs": -1})),
            "corrupt checksums in episode record",
        ),
        (lambda p: (p / "zarr.json").write_text("{not json"), "corrupt"),
    ],
)
def test_open_refuses_other_versions_layouts_and_corruption(store, damage, match):
    _append(store, 0)
    _append(store, 1)
    damage(store.path)
    with pytest.raises(DatasetError, match=match):
        DatasetStore.open(store.path)


def test_open_refuses_non_stores(tmp_path):
    import zarr

    with pytest.raises(FileNotFoundError):
        DatasetStore.open(tmp_path / "nothing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(DatasetError, match="not a zarr group"):
        DatasetStore.open(tmp_path / "empty")
    zarr.open_group(str(tmp_path / "plain.zarr"), mode="w").create_array("x", shape=(3,), dtype="f4")
    with pytest.raises(DatasetError, match="another layout"):
        DatasetStore.open(tmp_path / "plain.zarr")


def test_a_garbled_chunk_is_reported_when_read(store):
    _append(store, 0, rows=30)
    chunk = next(p for p in (store.path / "data" / "obs").rglob("*") if p.is_file() and p.name != "zarr.json")
    chunk.write_bytes(b"\x01" * 7)
    with pytest.raises(DatasetError, match=r"data/obs chunk c/0/0 \(rows 0 to 29, episode 0\) cannot be decoded"):
        DatasetStore.open(store.path).episode(0)


# ------------------------------------------------------------------ integrity: missing, truncated, rewritten chunks


def _three_episodes(store: DatasetStore) -> None:
    """Episodes 0, 1, 2 of 3000, 3000, 30 rows: rows 0-4095 lie in chunk 0, rows 4096-6029 in chunk 1."""
    assert store._group["data/obs"].chunks == (4096, 2)
    for i, (rows, source) in enumerate(((3000, "sim"), (3000, "real"), (30, "sim"))):
        _append(store, i, source, rows=rows)


def test_the_index_records_the_crc32_of_each_episodes_stored_rows(store):
    import zlib

    import zarr

    _three_episodes(store)
    records = json.loads((store.path / "meta" / "index.json").read_text())["episodes"]
    group = zarr.open_group(str(store.path), mode="r")
    start = 0
    for r in records:
        for name in ("obs", "act", "t"):
            rows = group[f"data/{name}"][start : r["end"]]
            assert rows.dtype == (np.float64 if name == "t" else np.float32)
            assert r["crc32"][name] == zlib.crc32(np.ascontiguousarray(rows, dtype=rows.dtype.newbyteorder("<")))
        start = r["end"]
    # the checksums are the store's business, not metadata
    assert set(DatasetStore.open(store.path).metadata(0)) == {
        "length",
        "source",
        "robot",
        "dt",
        "parameters",
        "seed",
        "software_version",
    }


@pytest.mark.parametrize(
    ("chunk", "match"),
    [
        ("data/obs/c/0/0", r"data/obs chunk c/0/0 \(rows 0 to 4095, episodes 0 to 1\) is missing"),
        ("data/obs/c/1/0", r"data/obs chunk c/1/0 \(rows 4096 to 6029, episodes 1 to 2\) is missing"),
        ("data/act/c/0/0", r"data/act chunk c/0/0 \(rows 0 to 4095, episodes 0 to 1\) is missing"),
        ("data/t/c/1", r"data/t chunk c/1 \(rows 4096 to 6029, episodes 1 to 2\) is missing"),
        ("meta/episode_ends/c/0", r"meta/episode_ends chunk c/0 \(rows 0 to 2, episodes 0 to 2\) is missing"),
    ],
)
def test_a_deleted_chunk_is_refused_on_open(store, chunk, match):
    _three_episodes(store)
    (store.path / chunk).unlink()  # zarr would read it back as zeros
    with pytest.raises(DatasetError, match=match) as info:
        DatasetStore.open(store.path, mode="r")
    message = str(info.value)
    assert message.startswith(f"{store.path}: ") and message.endswith("the store is corrupt") and "\n" not in message


def test_a_chunk_deleted_after_open_fails_the_checksum_when_read(store):
    _three_episodes(store)
    reader = DatasetStore.open(store.path, mode="r")
    (store.path / "data" / "obs" / "c" / "0" / "0").unlink()
    match = r"episode 0: data/obs rows 0 to 2999 do not match their checksum \(crc32 0x[0-9a-f]{8}, index.json"
    with pytest.raises(DatasetError, match=match):
        reader.episode(0)
    with pytest.raises(DatasetError, match=match):
        list(reader.episodes())


@pytest.mark.parametrize(
    ("chunk", "label"),
    [
        ("data/obs/c/0/0", r"data/obs chunk c/0/0 \(rows 0 to 4095, episodes 0 to 1\)"),
        ("data/act/c/1/0", r"data/act chunk c/1/0 \(rows 4096 to 6029, episodes 1 to 2\)"),
        ("data/t/c/0", r"data/t chunk c/0 \(rows 0 to 4095, episodes 0 to 1\)"),
    ],
)
def test_a_truncated_chunk_raises_a_dataset_error_on_every_read_path(store, tmp_path, chunk, label):
    _three_episodes(store)
    file = store.path / chunk
    file.write_bytes(file.read_bytes()[: file.stat().st_size // 2])
    reader = DatasetStore.open(store.path, mode="r")  # the file exists: found when decoded
    match = label + r" cannot be decoded \(RuntimeError: .*\); the store is corrupt$"
    for read in (
        lambda: reader.episode(1),
        lambda: list(reader.episodes()),
        lambda: list(reader.filter("real").episodes()),
        lambda: reader.filter("real", out=tmp_path / "real.zarr"),
        lambda: DatasetStore.merge([store.path], tmp_path / "merged.zarr"),
    ):
        with pytest.raises(DatasetError, match=match):
            read()


def test_a_truncated_episode_ends_chunk_is_refused_on_open(store):
    _three_episodes(store)
    file = store.path / "meta" / "episode_ends" / "c" / "0"
    file.write_bytes(file.read_bytes()[: file.stat().st_size // 2])
    with pytest.raises(DatasetError, match=r"meta/episode_ends chunk c/0 \(rows 0 to 2, episodes 0 to 2\) cannot be"):
        DatasetStore.open(store.path)


@pytest.mark.parametrize("name", ["data/obs", "data/act", "data/t"])
def test_a_chunk_rewritten_with_other_values_fails_the_checksum_of_its_episode_only(store, tmp_path, name):
    import zarr

    _three_episodes(store)
    # Rows 3000-3009 (episode 1, chunk 0) get other values, inside the specs, through zarr itself: the
    # chunk is a valid one, so only the checksum can tell.
    arr = zarr.open_group(str(store.path), mode="r+")[name]
    rows = arr[3000:3010]
    arr[3000:3010] = rows + 0.5 if name == "data/t" else -rows
    assert not np.array_equal(arr[3000:3010], rows)
    reader = DatasetStore.open(store.path, mode="r")
    _assert_episode(reader.episode(0), 0)
    _assert_episode(reader.episode(2), 2)
    assert [e.index for e in reader.filter("sim").episodes()] == [0, 2]
    match = rf"episode 1: {name} rows 3000 to 5999 do not match their checksum"
    episodes = reader.episodes()
    _assert_episode(next(episodes), 0)
    with pytest.raises(DatasetError, match=match):
        next(episodes)
    for read in (
        lambda: reader.episode(1),
        lambda: reader.filter("real").episode(0),
        lambda: reader.filter("real", out=tmp_path / "real.zarr"),
        lambda: DatasetStore.merge([store.path], tmp_path / "merged.zarr"),
    ):
        with pytest.raises(DatasetError, match=match):
            read()


def test_a_store_without_checksums_still_reads_and_takes_new_episodes(store, tmp_path):
    _three_episodes(store)
    index = store.path / "meta" / "index.json"
    assert all("crc32" in r for r in json.loads(index.read_text())["episodes"])

    def strip(doc):  # what a store written before the checksums looks like
        for r in doc["episodes"]:
            del r["crc32"]

    _rewrite_json(index, strip)
    old = DatasetStore.open(store.path)
    for i, ep in enumerate(old.episodes()):
        _assert_episode(ep, i)
    _assert_episode(old.episode(1), 1)
    merged = DatasetStore.merge([store.path], tmp_path / "m.zarr")  # the copy gets checksums
    assert all("crc32" in r for r in json.loads((merged.path / "meta" / "index.json").read_text())["episodes"])
    _assert_episode(merged.episode(2), 2)
    _append(old, 3, rows=20)
    mixed = DatasetStore.open(store.path, mode="r")
    assert ["crc32" in r for r in json.loads(index.read_text())["episodes"]] == [False, False, False, True]
    for i, ep in enumerate(mixed.episodes()):
        _assert_episode(ep, i)
    # the chunk check on open covers old stores too
    (store.path / "data" / "obs" / "c" / "1" / "0").unlink()
    with pytest.raises(DatasetError, match=r"data/obs chunk c/1/0 \(rows 4096 to 6049, episodes 1 to 3\) is missing"):
        DatasetStore.open(store.path, mode="r")


def test_all_zero_chunks_are_written_so_that_open_can_require_them(store):
    # zarr skips chunks equal to the fill value by default; here the actions of 5000 rows are zero
    obs, _, t = _episode(0, 5000)
    store.append_episode(obs, np.zeros((5000, 1)), t, source="real", dt=0.01, parameters={}, seed=None)
    assert (store.path / "data" / "act" / "c" / "0" / "0").is_file()
    assert (store.path / "data" / "act" / "c" / "1" / "0").is_file()
    ep = DatasetStore.open(store.path, mode="r").episode(0)
    assert ep.act.shape == (5000, 1) and not ep.act.any()
    (store.path / "data" / "act" / "c" / "1" / "0").unlink()
    with pytest.raises(DatasetError, match=r"data/act chunk c/1/0 \(rows 4096 to 4999, episode 0\) is missing"):
        DatasetStore.open(store.path, mode="r")


def test_left_over_chunks_past_the_commit_are_not_required(store, monkeypatch):
    _append(store, 0, rows=30)

    def fail():
        raise KeyboardInterrupt  # a kill between the data writes and the commit

    monkeypatch.setattr(store, "_write_index", fail)
    with pytest.raises(KeyboardInterrupt):
        _append(store, 1, rows=5000)  # rows 30-5029: chunk 1 holds left-over rows only
    monkeypatch.undo()
    left_over = [store.path / "data" / name for name in ("obs/c/1/0", "act/c/1/0", "t/c/1")]
    for file in left_over:
        file.unlink()  # exists, or unlink raises
    reopened = DatasetStore.open(store.path)
    assert len(reopened) == 1
    _assert_episode(reopened.episode(0), 0)
    _append(reopened, 2, rows=12)
    final = DatasetStore.open(store.path, mode="r")
    assert [e.index for e in final.episodes()] == [0, 1]
    _assert_episode(final.episode(1), 2)


def test_an_append_interrupted_before_its_commit_leaves_earlier_episodes(store, monkeypatch):
    _append(store, 0, rows=30)
    _append(store, 1, rows=30)

    def fail():
        raise KeyboardInterrupt  # stands for a kill between the data writes and the commit

    monkeypatch.setattr(store, "_write_index", fail)
    with pytest.raises(KeyboardInterrupt):
        _append(store, 2, rows=5000)
    monkeypatch.undo()
    assert len(store) == 2  # the writer's own view rolled back too
    reopened = DatasetStore.open(store.path)
    assert len(reopened) == 2
    # the arrays hold left-over rows past the commit; the next append writes over them
    assert reopened._group["data/obs"].shape[0] > reopened.metadata(-1)["length"] * 2
    _append(reopened, 3, rows=12)
    final = DatasetStore.open(store.path, mode="r")
    assert len(final) == 3
    for k, i in enumerate((0, 1, 3)):
        _assert_episode(final.episode(k), i)


_WRITER = textwrap.dedent(
    """
    import sys
    import numpy as np
    sys.path[:0] = [{root!r}, {tests!r}]
    from test_datasets import OBS, ACT, _append
    from softsim.datasets import DatasetStore
    store = DatasetStore.create({path!r}, robot="toy", obs_spec=OBS, act_spec=ACT)
    i = 0
    while True:
        _append(store, i, "real" if i % 3 == 0 else "sim", rows=int(np.random.default_rng(i).integers(2000, 9000)))
        i += 1
    """
)


@pytest.mark.parametrize("extra_delay_s", [0.0, 0.137])
def test_sigkill_mid_append_leaves_every_committed_episode_readable(tmp_path, extra_delay_s):
    path = tmp_path / "killed.zarr"
    script = _WRITER.format(
        root=str(Path(softsim.__file__).parents[1]), tests=str(Path(__file__).parent), path=str(path)
    )
    proc = subprocess.Popen([sys.executable, "-c", script], stderr=subprocess.PIPE)
    index = path / "meta" / "index.json"
    try:
        deadline = time.monotonic() + 60.0
        while time.monotonic() < deadline:  # wait until a few episodes are committed
            if proc.poll() is not None:
                pytest.fail(f"writer exited early: {proc.stderr.read().decode()}")
            try:
                if len(json.loads(index.read_text())["episodes"]) >= 4:
                    break
            except (FileNotFoundError, ValueError, KeyError):
                pass
            time.sleep(0.005)
        else:
            pytest.fail("writer committed nothing within 60 s")
        time.sleep(extra_delay_s)
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
    assert proc.returncode == -signal.SIGKILL
    store = DatasetStore.open(path)
    n = len(store)
    assert n >= 4
    for i, ep in enumerate(store.episodes()):
        _assert_episode(ep, i)
        assert ep.source == ("real" if i % 3 == 0 else "sim")
    # the killed store stays writable, and the new episode lands after the committed ones
    _append(store, n, rows=50)
    again = DatasetStore.open(path, mode="r")
    assert len(again) == n + 1
    _assert_episode(again.episode(n), n)
