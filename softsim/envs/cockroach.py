"""The cockroach's corridor task: walk along a straight corridor, steered by stimuli (``softsim/Cockroach-v0``).

Observation (5 components, float64): the animal's 3 (:data:`softsim.cockroach.observe.OBS_SPEC`: body x,
y [m] 0-1, unwrapped heading [rad] 2), then the corridor's heading [rad] 3 and the animal's signed
lateral offset from the corridor's centre line [m] 4 (positive to the left of the corridor's direction).
Action: stimulus code in [0, 3] (rounded to the nearest code: none, left antenna, right antenna, cerci)
and current [uA] in [40, 160], the plant's :data:`softsim.cockroach.observe.ACT_SPEC`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from softsim.cockroach.config import RANDOM_EFFECTS, CockroachConfig
from softsim.cockroach.model import sample_random_effects
from softsim.cockroach.plant import DEFAULT_CONTROL_DT, CockroachPlant
from softsim.envs.core import SoftsimEnv, SoftsimVectorEnv, metadata
from softsim.envs.render import PlanarRecorder, finish_axes
from softsim.envs.task import Task, write_rows
from softsim.params import check_positive, check_scalar
from softsim.spec import Spec
from softsim.tensors import host


class CockroachCorridor(Task):
    """Walk along a corridor of half-width ``half_width`` that starts at the animal's start position.

    Each episode draws the corridor's heading uniformly in [-``max_corridor_angle``,
    ``max_corridor_angle``] (the animal starts heading 0) and restarts the animal with a fresh random
    stream (walk/stop bouts, heading noise, response latencies and outcomes drawn anew). A seeded reset
    also draws each world's animal, its random effects (models.md 3.3, as
    :func:`softsim.cockroach.model.sample_random_effects` draws them, from the world's generator), every
    animal a responder (as in ``softsim datagen cockroach``); unseeded resets keep the animals.

    Reward per step: the progress [m] along the corridor's direction in that step. Terminated when the
    animal leaves the corridor (``|lateral offset| > half_width``); truncated after ``time_limit``. Info:
    ``progress`` [m] along the corridor since the start and ``lateral_offset`` [m].

    Args:
        world_count: number of worlds.
        device: Warp device.
        time_limit: episode length [s].
        half_width: half the corridor's width [m].
        max_corridor_angle: largest corridor heading [rad] relative to the animal's start heading, in
            [0, pi).
        config: the animal (``CockroachConfig()``, the legged template, by default).
        array_backend: ``"numpy"`` or ``"torch"`` (see :class:`softsim.envs.task.Task`).

    Raises:
        ValueError: on a bad option.
    """

    name = "cockroach-corridor"

    def __init__(
        self,
        world_count: int,
        *,
        device: str | None = None,
        time_limit: float = 60.0,
        half_width: float = 0.1,
        max_corridor_angle: float = math.pi / 6.0,
        config: CockroachConfig | None = None,
        array_backend: str = "numpy",
    ):
        self.config = config if config is not None else CockroachConfig()
        self.half_width = check_positive("half_width", half_width, "m")
        self.max_corridor_angle = check_scalar("max_corridor_angle", max_corridor_angle, "rad", low=0.0)
        if self.max_corridor_angle >= math.pi:
            raise ValueError(f"max_corridor_angle = {max_corridor_angle!r} rad is outside the allowed range [0, pi)")
        self.task_spec = Spec(
            names=("corridor_heading", "lateral_offset"),
            units=("rad", "m"),
            low=(-self.max_corridor_angle, -math.inf),
            high=(self.max_corridor_angle, math.inf),
        )
        self._effects = None
        super().__init__(world_count, device=device, time_limit=time_limit, array_backend=array_backend)
        self.corridor_heading = self.zeros(self.world_count)
        """Heading of every world's corridor [rad]."""
        self._stream = np.zeros(self.world_count, dtype=np.uint32)  # host: written only into restarted worlds
        self._progress = self.zeros(self.world_count)

    def _build_plant(self) -> CockroachPlant:
        effects = {} if self._effects is None else self._effects
        return CockroachPlant(
            self.config,
            world_count=self.world_count,
            device=self.device,
            control_dt=DEFAULT_CONTROL_DT,
            responder=1.0,
            **effects,
        )

    def _plant_state(self):
        return self.plant.state_0

    def _reseed(self, worlds, rngs: Sequence[np.random.Generator]) -> None:
        if len(worlds) != self.world_count:
            raise ValueError("new animals are drawn for every world at once (on a seeded reset)")
        draws = [sample_random_effects(self.config, 1, int(rng.integers(0, 2**31 - 1))) for rng in rngs]
        self._effects = {
            name: np.concatenate([d[name] for d in draws]) for name in RANDOM_EFFECTS if name != "responder"
        }
        self.plant = self._build_plant()
        self._record_start()

    def _draw(self, worlds, rngs: Sequence[np.random.Generator]) -> None:
        headings, streams = [], []
        for rng in rngs:
            headings.append(rng.uniform(-self.max_corridor_angle, self.max_corridor_angle))
            streams.append(rng.integers(0, 2**32, dtype=np.uint32))
        self.corridor_heading[worlds] = self.asarray(headings)
        self._stream[host(worlds)] = streams

    def _after_restore(self, worlds) -> None:
        # The restored state carries the animal's start stream; each episode gets its own (a Warp random
        # state is any uint32).
        write_rows(self.plant.state_0.rng, worlds, self._stream[host(worlds)])

    def _frame(self):
        """(progress, lateral offset) [m] of every world in its corridor's frame."""
        d = self.robot_obs[:, :2] - self._start_obs[:, :2]
        c, s = self.xp.cos(self.corridor_heading), self.xp.sin(self.corridor_heading)
        return d[:, 0] * c + d[:, 1] * s, -d[:, 0] * s + d[:, 1] * c

    def _begin(self, worlds) -> None:
        self._progress[worlds] = self._frame()[0][worlds]

    def _task_obs(self):
        return self.xp.column_stack([self.corridor_heading, self._frame()[1]])

    def _score(self, actions):
        progress, lateral = self._frame()
        reward = progress - self._progress
        self._progress = progress
        info = {"progress": progress, "lateral_offset": lateral}
        return reward, abs(lateral) > self.half_width, info

    def _corridor(self, length: float) -> np.ndarray:
        """World 0's corridor outline from 0.1 m behind the start to ``length`` ahead [m], shape (5, 2)."""
        start = host(self._start_obs[0, :2])
        a = float(self.corridor_heading[0])
        along, normal = np.array([math.cos(a), math.sin(a)]), np.array([-math.sin(a), math.cos(a)])
        corners = [(-0.1, -1.0), (length, -1.0), (length, 1.0), (-0.1, 1.0), (-0.1, -1.0)]
        return np.array([start + s * along + side * self.half_width * normal for s, side in corners])

    def draw_top(self, ax) -> None:
        trail = np.array(self.trail)
        ahead = max(0.5, float(self._frame()[0][0]) + 0.2)
        corridor = self._corridor(ahead)
        ax.fill(corridor[:, 0], corridor[:, 1], color="tab:green", alpha=0.15)
        ax.plot(corridor[:, 0], corridor[:, 1], color="tab:green", linewidth=0.8)
        ax.plot(trail[:, 0], trail[:, 1], color="tab:orange", linewidth=0.8)
        x, y, heading = host(self.robot_obs[0, :3])
        ax.annotate(
            "",
            xy=(x + 0.05 * math.cos(heading), y + 0.05 * math.sin(heading)),
            xytext=(x, y),
            arrowprops={"arrowstyle": "->", "color": "tab:blue", "linewidth": 1.5},
        )
        points = np.vstack([corridor, trail])
        low, high = points.min(axis=0) - 0.05, points.max(axis=0) + 0.05
        ax.set_xlim(low[0], high[0])
        ax.set_ylim(low[1], high[1])
        t = int(self.elapsed[0]) * self.control_dt
        progress, lateral = (float(v[0]) for v in self._frame())
        finish_axes(
            ax, f"cockroach-corridor, world 0\nt = {t:.1f} s, progress {progress:.2f} m, offset {lateral:+.2f} m"
        )

    def make_recorder(self, path: Path) -> PlanarRecorder:
        return PlanarRecorder(path, app_id="softsim_cockroach_corridor")

    def log_frame(self, recorder: PlanarRecorder, frame: int, time: float) -> None:
        recorder.set_time(frame, time)
        progress, lateral = (float(v[0]) for v in self._frame())
        recorder.lines("corridor", [self._corridor(max(0.5, progress + 0.2))], color=[60, 180, 75], radius=0.003)
        recorder.lines("cockroach/trail", [np.array(self.trail)], color=[255, 127, 14], radius=0.002)
        x, y, heading = host(self.robot_obs[0, :3])
        recorder.arrow(
            "cockroach/body", (x, y), (0.05 * math.cos(heading), 0.05 * math.sin(heading)), color=[31, 119, 180]
        )
        recorder.scalars("progress", progress)
        recorder.scalars("lateral_offset", lateral)


class CockroachCorridorVectorEnv(SoftsimVectorEnv):
    """``softsim/Cockroach-v0`` as a vector env: :class:`CockroachCorridor` over ``num_envs`` worlds of one plant.

    See :class:`softsim.envs.core.SoftsimVectorEnv` for the arguments; ``**task_options`` are
    :class:`CockroachCorridor`'s.
    """

    task_class = CockroachCorridor
    metadata = metadata(DEFAULT_CONTROL_DT, vector=True)


class CockroachCorridorEnv(SoftsimEnv):
    """``softsim/Cockroach-v0`` as a one-world env (see :class:`softsim.envs.core.SoftsimEnv`,
    :class:`CockroachCorridor`)."""

    task_class = CockroachCorridor
    metadata = metadata(DEFAULT_CONTROL_DT, vector=False)
