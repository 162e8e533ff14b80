"""Work spread over a Ray cluster, results back in order: what ``softsim datagen --ray`` runs on.

The pattern is the one the dataset store needs (research/wave2-anchors.md: concurrent zarr appends lose
rows): tasks compute, the driver writes. :func:`ordered_map` submits one Ray task per item, keeps a window
of them in flight, and yields their results in the items' order, so the driver appends exactly what a
local run appends, in the same order. A task whose worker process dies (a killed or crashed worker, a
lost node) is re-run by Ray (``max_retries``); an exception raised by the task itself is not retried and
reaches the caller as that exception. Nothing is written by a task, so a failure never leaves part of
a result behind.

Ray is an optional dependency (the ``ray`` extra) and is imported only here, when a cluster is used.
"""

from __future__ import annotations

import contextlib
import math
from collections import deque
from collections.abc import Callable, Iterable, Iterator

__all__ = ["RAY_MISSING", "add_ray_option", "cluster", "ordered_map", "ray_module"]

RAY_MISSING = "Ray is not installed: pip install 'softsim[ray]'"
"""The one-line error when Ray is asked for and absent."""


def add_ray_option(parser, what: str) -> None:
    """Add ``--ray [ADDRESS]`` to a command's parser: absent, None; alone, ``""`` ($RAY_ADDRESS, else a local
    cluster); with an address, that address. ``what`` says what runs as tasks (for the help)."""
    parser.add_argument(
        "--ray",
        nargs="?",
        const="",
        default=None,
        metavar="ADDRESS",
        help=f"{what} as tasks on the Ray cluster at ADDRESS (none: $RAY_ADDRESS, else a local cluster); "
        "needs the ray extra",
    )


def ray_module():
    """The ``ray`` module.

    Raises:
        ValueError: :data:`RAY_MISSING` when Ray is not installed.
    """
    try:
        import ray
    except ImportError:
        raise ValueError(RAY_MISSING) from None
    return ray


@contextlib.contextmanager
def cluster(address: str | None = None, *, num_cpus: int | None = None):
    """Connect to a Ray cluster for the block; yield the ``ray`` module.

    Args:
        address: the cluster (``"auto"``, ``"HOST:6379"``, ``"ray://HOST:10001"``); None: ``$RAY_ADDRESS`` if
            set, else a local cluster started on this machine for the block.
        num_cpus: CPUs of a local cluster started here (default: all).

    If this process is connected to a cluster already (``ray.init`` was called), that connection is used
    and left open.

    Raises:
        ValueError: Ray missing, or no cluster at ``address`` (one line, naming it).
    """
    ray = ray_module()
    if ray.is_initialized():
        yield ray
        return
    try:
        ray.init(
            address=address,
            num_cpus=num_cpus if address is None else None,
            include_dashboard=False,
            log_to_driver=False,
            configure_logging=False,
        )
    except (ConnectionError, RuntimeError, ValueError) as err:
        where = address or "the local machine"
        raise ValueError(f"--ray: cannot connect to a Ray cluster at {where}: {' '.join(str(err).split())}") from None
    try:
        yield ray
    finally:
        ray.shutdown()


def ordered_map(
    fn: Callable,
    items: Iterable,
    *,
    num_cpus: float = 1.0,
    num_gpus: float = 0.0,
    max_retries: int = 3,
    window: int | None = None,
) -> Iterator:
    """``fn(item)`` for each item as Ray tasks on the connected cluster, yielded in the items' order.

    Args:
        fn: a module-level function (the workers import it) of one picklable argument.
        items: the arguments.
        num_cpus, num_gpus: resources of each task (fractions allowed: ``num_gpus=0.25`` packs four tasks
            on a GPU).
        max_retries: re-runs of a task whose worker died.
        window: tasks in flight at once; default twice the cluster's CPUs divided by ``num_cpus`` (at least 2).

    Raises:
        ValueError: a bad resource count or window. An exception of ``fn`` is raised as itself; a task that
            still fails after its retries raises Ray's error. On any of these, or Ctrl-C, the tasks in
            flight are cancelled.
    """
    ray = ray_module()
    for name, value in (("num_cpus", num_cpus), ("num_gpus", num_gpus)):
        if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value) or value < 0:
            raise ValueError(f"{name} = {value!r} must be a finite number >= 0")
    if window is None:
        cpus = float(ray.cluster_resources().get("CPU", 1.0))
        window = max(2, int(2 * cpus / num_cpus) if num_cpus > 0 else 2 * int(cpus))
    if isinstance(window, bool) or not isinstance(window, int) or window < 1:
        raise ValueError(f"window = {window!r} must be an integer >= 1")
    task = ray.remote(num_cpus=num_cpus, num_gpus=num_gpus, max_retries=max_retries, retry_exceptions=False)(fn)
    pending: deque = deque()
    try:
        for item in items:
            pending.append(task.remote(item))
            if len(pending) >= window:
                yield _result(ray, pending.popleft())
        while pending:
            yield _result(ray, pending.popleft())
    finally:  # an error, Ctrl-C or a caller that stopped early: nothing keeps running for nobody
        for ref in pending:
            ray.cancel(ref, force=True)
        for ref in pending:  # collect their outcomes, so that Ray does not report them later as unhandled
            with contextlib.suppress(Exception):
                ray.get(ref, timeout=10)


def _result(ray, ref):
    try:
        return ray.get(ref)
    except ray.exceptions.RayTaskError as err:  # the task's own exception, as itself
        cause = getattr(err, "cause", None)
        if isinstance(cause, BaseException):
            raise cause from None
        raise
