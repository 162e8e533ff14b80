"""The trial runner every scene shares: seeded per-trial draws, one batched plant per controller, the
staggered period loop, and the controllers spread over processes.

:func:`run_on_ray` spreads the trials themselves (parts of a run's trials, each controller apart) over a
Ray cluster; each part runs with the draws its trials have in the whole run, so the records are again the
same as one local call's.

A scene compares controllers over the same trials. Each controller is a :class:`Group`: one batched plant
with a world per trial (the same draws for every controller) and whatever the controller does per period
for all trials at once. :func:`run_periods` steps the groups staggered: while one group's plant steps on a
second thread (a Warp launch releases the GIL), the next group's controllers plan; by the time a group
comes round again its step is done. :func:`run_lanes` spreads the groups over processes (on the 2-core CPU,
the two sampling controllers on separate cores); the groups share nothing but their seeds, so the records
are the same for any count.
"""

from __future__ import annotations

import contextlib
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from functools import partial

import numpy as np

__all__ = [
    "PLANTS",
    "BridgedView",
    "Group",
    "PlantView",
    "RayConfig",
    "check_count",
    "check_plant",
    "check_seed",
    "close_plants",
    "default_processes",
    "refuse_options",
    "run_checkpoint_lanes",
    "run_lanes",
    "run_on_ray",
    "run_periods",
    "stream_seed",
    "trial_rng",
]


PLANTS = ("sim", "emulator", "twin")
"""What a scene's trials can run on: ``sim``, softsim's simulated robot stepped directly; ``emulator``, each
robot behind its emulated firmware, driven through the bridge's wire protocol on a simulated clock;
``twin``, the robot's lab twin behind the same firmware (docs/sim-to-real.md). Each scene says which it
takes."""


def check_plant(plant, plants=PLANTS) -> str:
    """``plant`` if it is one of ``plants``, else a one-line ValueError naming them."""
    if not isinstance(plant, str) or plant not in plants:
        raise ValueError(f"plant = {plant!r} is not one of the plants this scene runs on: {', '.join(plants)}")
    return plant


def refuse_options(plant: str, config, refused: dict) -> None:
    """A ValueError if ``config`` (a dataclass) sets a field that ``plant`` cannot honour.

    ``refused`` maps a plant to ``(fields, reason)``: on that plant each of ``fields`` must keep its default
    (the plant sets it itself, ``reason`` says how); a field given another value is named, with the value
    and the default, in one line. A plant not in ``refused`` honours every field.
    """
    import dataclasses

    if plant not in refused:
        return
    fields, reason = refused[plant]
    defaults = {f.name: f.default for f in dataclasses.fields(config)}
    given = [name for name in fields if getattr(config, name) != defaults[name]]
    if given:
        named = ", ".join(f"{name} = {getattr(config, name)!r} (default {defaults[name]!r})" for name in given)
        raise ValueError(
            f"plant = {plant!r} cannot honour {type(config).__name__}.{named}: {reason}; "
            "leave it at its default or run on another plant"
        )


class PlantView:
    """A batch of one robot's plants as a scene's groups drive it: ``reset``, ``step``, the control period and
    the world count. Each robot's view adds the truth its scene measures (:mod:`scenes.fish_plants`,
    :mod:`scenes.cockroach_plants`)."""

    def __init__(self, plant):
        self.plant = plant
        self.control_dt, self.world_count = plant.control_dt, plant.world_count

    def reset(self) -> np.ndarray:
        return self.plant.reset()

    def step(self, u) -> np.ndarray:
        return self.plant.step(u)


class BridgedView(PlantView):
    """A :class:`PlantView` of robots behind their emulated devices: it closes their links and reports them."""

    def close(self) -> None:
        self.plant.close()

    def link_statistics(self) -> dict:
        return self.plant.link_statistics()


def close_plants(groups) -> None:
    """Close every group's plant that has a ``close`` (the emulated plants' links)."""
    for g in groups:
        if hasattr(g.plant, "close"):
            g.plant.close()


def check_count(name: str, value) -> int:
    """``value`` as an int if it is an integer >= 1, else a ValueError naming ``name``."""
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
        raise ValueError(f"{name} = {value!r} must be an integer >= 1")
    return int(value)


def check_seed(seed) -> int:
    """``seed`` as an int if it is an integer >= 0, else a ValueError."""
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ValueError(f"seed = {seed!r} must be an integer >= 0")
    return int(seed)


def default_processes(device: str | None) -> int:
    """Processes a scene spreads its controllers over by default: 2 on a CPU device with at least 2 cores
    (the two sampling controllers on separate cores), else 1."""
    import os

    from softsim.device import resolve_device

    return 2 if resolve_device(device) == "cpu" and (os.cpu_count() or 1) >= 2 else 1


def trial_rng(seed: int, trial: int) -> np.random.Generator:
    """The generator of one trial's plant draws: ``SeedSequence([seed, trial])`` alone, so that a trial's
    robot does not depend on how many trials run or which controllers."""
    return np.random.default_rng(np.random.SeedSequence([seed, trial]))


def stream_seed(seed: int, *key: int) -> int:
    """A 32-bit seed of the stream ``key`` of run ``seed`` (e.g. ``(1,)`` the sensor noise, ``(2, i)`` trial
    ``i``'s sampler): ``SeedSequence(seed, spawn_key=key)``."""
    return int(np.random.SeedSequence(seed, spawn_key=key).generate_state(1)[0])


@dataclass(frozen=True, kw_only=True)
class RayConfig:
    """Where a scene's trials run when they run on Ray (:func:`run_on_ray`).

    Raises:
        ValueError: ``part_trials`` not an integer >= 1.
    """

    address: str | None = None
    """The cluster (``"auto"``, ``"HOST:6379"``, ``"ray://HOST:10001"``); None: ``$RAY_ADDRESS``, else a local
    cluster for the run."""
    part_trials: int = 10
    """Trials per task (each controller's trials are split into parts of this many). [choice]"""

    def __post_init__(self):
        check_count("part_trials", self.part_trials)


class Group:
    """One controller over all trials: its batched plant and what it does each period.

    A scene subclasses it: :meth:`plan` returns the plant's inputs (W, m) for period ``k`` from the
    observation (W, o) the plant gave; :meth:`observe` keeps the records of the state after a step (and of
    the initial state, ``k = 0``, from :meth:`start`).

    Attributes:
        name: the controller's name.
        plant: a batched plant with ``reset() -> obs`` and ``step(U) -> obs``.
    """

    def __init__(self, name: str, plant):
        self.name = name
        self.plant = plant

    def start(self):
        """Reset the plant, keep the initial records; return the first observation."""
        obs = self.plant.reset()
        self.observe(0, obs)
        return obs

    def plan(self, k: int, obs):
        """The plant's inputs (W, m) for period ``k``."""
        raise NotImplementedError

    def observe(self, k: int, obs) -> None:
        """Keep the records of the state at the start of period ``k`` (after ``k`` steps)."""
        raise NotImplementedError


class _Inline:
    """An executor that runs each call at once (for CUDA plants, which are asynchronous already)."""

    def submit(self, fn, *args):
        future = Future()
        future.set_result(fn(*args))
        return future

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False


def _plant_executor(device: str, name: str):
    """Where plants step: a second thread on CPU (a Warp launch releases the GIL), inline elsewhere."""
    if device == "cpu":
        return ThreadPoolExecutor(max_workers=1, thread_name_prefix=f"{name}-plant")
    return _Inline()


def run_periods(groups: list[Group], steps: int, *, device: str, name: str, progress: bool, before=None) -> None:
    """Run ``steps`` control periods of every group, staggered (module docstring).

    Args:
        groups: the controllers; each plans, then its plant steps while the next group plans.
        steps: control periods.
        device: the plants' Warp device (``"cpu"``: plants step on a second thread).
        name: the progress bar's label.
        progress: show a bar of periods.
        before: optional ``before(k)`` called at the start of each period (e.g. to move the cost's reference).
    """
    from tqdm import tqdm

    obs = {g.name: g.start() for g in groups}
    stepping: dict = {}
    bar = tqdm(total=steps, unit="period", disable=not progress, desc=name)
    with bar, _plant_executor(device, name) as pool:  # the bar ends its line on an interruption too
        for k in range(steps):
            if before is not None:
                before(k)
            for g in groups:
                if g.name in stepping:
                    obs[g.name] = stepping.pop(g.name).result()
                    g.observe(k, obs[g.name])
                commands = g.plan(k, obs[g.name])
                stepping[g.name] = pool.submit(g.plant.step, commands)
            bar.update(1)
        for g in groups:
            obs[g.name] = stepping.pop(g.name).result()
            g.observe(steps, obs[g.name])


@contextlib.contextmanager
def _interrupts_ignored():
    """SIGINT ignored while worker processes are spawned, so that they inherit that.

    Ctrl-C reaches the whole process group; a Python started with SIGINT ignored never raises
    KeyboardInterrupt, so the workers print nothing and the parent stops them. Outside the main thread
    (where signal handlers cannot be set) this does nothing.
    """
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def _lane(fn, threads: int, kwargs: dict) -> dict:
    """``fn(**kwargs)`` in a worker process, with ``threads`` torch threads and no bar."""
    import threading

    import torch
    from tqdm import tqdm

    # tqdm's default lock is a multiprocessing semaphore, even for a disabled bar; a worker stopped on
    # Ctrl-C would leave it behind (and the resource tracker warn). A worker draws no bar: a thread lock.
    tqdm.set_lock(threading.RLock())
    torch.set_num_threads(threads)
    return fn(**kwargs)


def run_lanes(fn, *, controllers, processes: int, lead: dict | None = None, combine: dict | None = None, **kwargs):
    """``fn(controllers=..., **kwargs)`` with the controllers split over ``processes`` processes; the same
    result as one call.

    The first lane runs in this process (with the ``lead`` keyword arguments, e.g. the progress bar and the
    frames to record; it keeps this process's torch thread setting), the others in spawned worker
    processes with one torch thread each. ``fn`` must be a module-level function (the workers import it)
    returning a dict with ``"groups"`` (one entry per controller); the other entries are the first lane's,
    except those in ``combine`` (``{key: function of the list of every lane's values}``).

    Ctrl-C (or an error) in this process terminates the workers and re-raises.
    """
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    controllers = tuple(controllers)
    lead = lead or {}
    lanes = [list(controllers[i::processes]) for i in range(min(check_count("processes", processes), len(controllers)))]
    if len(lanes) == 1:
        return fn(controllers=controllers, **lead, **kwargs)
    context = multiprocessing.get_context("spawn")
    before = set(multiprocessing.active_children())
    pool = ProcessPoolExecutor(max_workers=len(lanes) - 1, mp_context=context)
    workers: set = set()
    try:
        with _interrupts_ignored():  # workers start with Ctrl-C ignored: the parent alone handles it
            futures = [pool.submit(_lane, fn, 1, {**kwargs, "controllers": lane}) for lane in lanes[1:]]
            workers = set(multiprocessing.active_children()) - before
        first = fn(controllers=lanes[0], **lead, **kwargs)
        others = [f.result() for f in futures]
    except BaseException:  # Ctrl-C or an error here: the other lanes' work is lost, stop it now
        for process in workers:
            process.terminate()
        pool.shutdown(wait=True, cancel_futures=True)  # joins the pool's threads, closes its queues
        raise
    pool.shutdown()
    results = [first, *others]
    combine = combine or {}
    merged = {k: v for k, v in first.items() if k != "groups" and k not in combine}
    for key, how in combine.items():
        merged[key] = how([r[key] for r in results])
    merged["groups"] = {c: next(r["groups"][c] for r in results if c in r["groups"]) for c in controllers}
    return merged


def _first_given(values):
    return next((v for v in values if v is not None), None)


def run_checkpoint_lanes(
    fn, model_path, task, *, processes: int, controllers, progress=False, keep_frames=False, **kwargs
):
    """:func:`run_lanes` of a scene's ``fn(model_path, task, controllers=..., ...)`` (a module-level function that
    loads its checkpoint in each process): the progress bar and the frames in the first lane, the filter's
    bound ``"eps"`` from whichever lane has one."""
    return run_lanes(
        partial(fn, str(model_path), task),
        controllers=tuple(controllers),
        processes=processes,
        lead={"progress": progress, "keep_frames": keep_frames},
        combine={"eps": _first_given},
        **kwargs,
    )


def _ray_part(job) -> dict:
    """One Ray task of :func:`run_on_ray`: one controller on one part of the trials, one torch thread."""
    fn, controller, first, count, total, kwargs = job
    return _lane(fn, 1, {**kwargs, "controllers": (controller,), "trials": count, "trial_window": (first, total)})


def run_on_ray(
    fn,
    *,
    controllers,
    trials: int,
    part_trials: int = 10,
    address: str | None = None,
    progress: bool = False,
    name: str = "trials",
    keep_frames: bool = False,
    combine: dict | None = None,
    join: dict | None = None,
    **kwargs,
) -> dict:
    """``fn`` over every controller and every part of ``part_trials`` trials as Ray tasks
    (:func:`softsim.scaleout.ordered_map`), joined into the result of one local call.

    ``fn(controllers=(c,), trials=n, trial_window=(first, trials), keep_frames=..., **kwargs)`` must run
    trials ``first`` to ``first + n - 1`` of the run with their own draws (a module-level function, picklable
    arguments). The parts' records are concatenated along the trial axis in trial order, ``"parameters"``
    too; the other entries are the first part's, except those in ``combine`` (``{key: function of the list
    of every part's values}``); ``join`` gives a function for a record entry that is not an array (``{key:
    function of the list of the parts' values}``). ``"frames"`` come from the first controller's part
    holding trial 0.

    Raises:
        ValueError: Ray missing or no cluster at ``address`` (one line); a task's own error as itself.
    """
    from tqdm import tqdm

    from softsim import scaleout

    controllers = tuple(controllers)
    check_count("trials", trials)
    check_count("part_trials", part_trials)
    parts = [(first, min(part_trials, trials - first)) for first in range(0, trials, part_trials)]
    jobs = [
        (fn, c, first, count, trials, {**kwargs, "keep_frames": keep_frames and c == controllers[0]})
        for c in controllers
        for first, count in parts
    ]
    with scaleout.cluster(address):
        bar = tqdm(total=len(jobs), unit="part", disable=not progress, desc=name)
        results = []
        with bar:
            for result in scaleout.ordered_map(_ray_part, jobs):
                results.append(result)
                bar.update(1)
    combine, join = combine or {}, join or {}
    first = results[0]
    merged = {k: v for k, v in first.items() if k not in ("groups", "parameters", "frames") and k not in combine}
    for key, how in combine.items():
        merged[key] = how([r[key] for r in results])
    merged["parameters"] = [p for r in results[: len(parts)] for p in r["parameters"]]
    if keep_frames:
        merged["frames"] = first["frames"]
    merged["groups"] = {}
    for i, c in enumerate(controllers):
        pieces = [r["groups"][c] for r in results[i * len(parts) : (i + 1) * len(parts)]]
        merged["groups"][c] = {
            key: join[key]([p[key] for p in pieces])
            if key in join
            else np.concatenate([p[key] for p in pieces], axis=0)
            for key in pieces[0]
        }
    return merged
