"""The cockroach scenes' controllers as trial-runner groups (:class:`scenes.trials.Group`): each one controller
over every animal, with the tracker, the stimulation schedules and the records every cockroach scene keeps;
:func:`scenes.cockroach_trials.simulate` builds them."""

from __future__ import annotations

import math
import time
from abc import ABC, abstractmethod

import numpy as np

from scenes.cockroach_limits import StimulusSchedule
from scenes.cockroach_settings import NO_STIMULUS_UA, CockroachControllerConfig, CockroachTrialConfig
from scenes.trials import Group

__all__ = ["CockroachGroup", "ContinuousStimulation", "NoStimulation", "SamplingStimulation"]


class CockroachGroup(Group, ABC):
    """One controller over every animal: the plant, the tracker, the stimulation schedules and the records.

    Subclasses choose the codes and currents (:meth:`choose`); this class checks each train against the
    animal's schedule before it is sent (a refused train becomes no stimulus and is counted), stops
    stimulating an animal once its trial is done, and keeps the records. ``plant`` is one of
    :mod:`scenes.cockroach_plants` (the observation the controller sees, the truth the records keep)."""

    def __init__(self, name, plant, task, *, camera_seeds, trial_config: CockroachTrialConfig, frames):
        super().__init__(name, plant)
        self.task, self.trial_config, self.frames = task, trial_config, frames
        self.rngs = [np.random.default_rng(s) for s in camera_seeds]
        self.schedules = [StimulusSchedule(period=task.control_dt) for _ in camera_seeds]
        self.round, self.clock = 0, 0.0
        self.rows: dict[str, list] = {}

    # ---- a round: one trial of every animal
    def start(self):
        obs = self.plant.reset() if self.round == 0 else self.plant.pick_up()
        self.previous = None
        self.done = np.zeros(self.plant.world_count, dtype=bool)
        self.trial = {key: [] for key in ("pose", "measured", "commands", "refused", "gain", "step_s")}
        self.trial.update({key: [] for key in ("intervened", "fallback", "h", "mismatch", "prediction_error")})
        self.trial["stimulations_before"] = np.array([s.count for s in self.schedules])
        self.observe(0, obs)
        return obs

    def observe(self, k, obs) -> None:
        W = obs.shape[0]
        noise = np.array([rng.normal(0.0, 1.0, 3) for rng in self.rngs])
        measured = np.asarray(obs, dtype=np.float64).copy()
        if self.plant.scene_camera:  # through the bridge the observation is the tracker's already
            measured[:, :2] += self.trial_config.camera_noise * noise[:, :2]
            measured[:, 2] += self.trial_config.heading_noise * noise[:, 2]
        previous = measured if self.previous is None else self.previous
        self.state = _state(previous, measured, self.task.control_dt)
        self.previous = measured
        pose = self.plant.pose(obs)  # the truth (scenes.cockroach_plants)
        self.trial["pose"].append(pose)
        self.trial["measured"].append(measured)
        self.trial["gain"].append(self.plant.gain())
        self.done |= pose[:, 0] >= self.task.target
        if self.frames is not None and self.round == 0:
            self.frames.append((pose[0].copy(), self.plant.stance_foot()))  # the stance foot: None if averaged
        assert measured.shape == (W, 3)

    def plan(self, k, obs):
        now = self.clock + k * self.task.control_dt
        t0 = time.perf_counter()
        codes, amps, extra = self.choose(k, now)
        spent = extra.pop("step_s", np.full(len(codes), (time.perf_counter() - t0) / len(codes)))
        refused = np.zeros(len(codes), dtype=bool)
        for a, schedule in enumerate(self.schedules):
            if self.done[a]:
                codes[a] = 0
            if codes[a] and schedule.refusal(int(codes[a]), now) is not None:
                refused[a], codes[a] = True, 0
            schedule.record(int(codes[a]), now)
        amps = np.where(codes > 0, amps, NO_STIMULUS_UA)
        commands = np.column_stack([codes.astype(np.float64), amps])
        self.sent(commands)
        self.trial["commands"].append(commands)
        self.trial["refused"].append(refused)
        self.trial["step_s"].append(np.asarray(spent, dtype=np.float64))
        n = len(codes)
        for key, default in (("intervened", False), ("fallback", False)):
            self.trial[key].append(np.asarray(extra.get(key, np.full(n, default)), dtype=bool))
        for key in ("h", "mismatch", "prediction_error"):
            self.trial[key].append(np.asarray(extra.get(key, np.full(n, math.nan)), dtype=np.float64))
        return commands

    @abstractmethod
    def choose(self, k: int, now: float):
        """Codes (W,) int, currents (W,) [uA] and per-animal extras for period ``k`` at clock ``now`` [s]."""

    def sent(self, commands: np.ndarray) -> None:
        """The commands sent this period (after the limits), for a controller that keeps a history."""

    def finish_round(self, steps: int) -> None:
        """Close the round's records and let the animals rest ``trial_config.rest`` seconds unstimulated."""
        for key, values in self.trial.items():
            if key != "stimulations_before":
                self.rows.setdefault(key, []).append(np.stack(values, axis=1))
        self.rows.setdefault("stimulations_before", []).append(self.trial["stimulations_before"])
        dt = self.task.control_dt
        rest = round(self.trial_config.rest / dt)
        idle = np.column_stack([np.zeros(self.plant.world_count), np.full(self.plant.world_count, NO_STIMULUS_UA)])
        for _ in range(rest):
            self.plant.step(idle)
            self.sent(idle)
        self.clock += (steps + rest) * dt
        self.round += 1

    def records(self, trials: int) -> dict:
        """Records over (trial, period): trial ``a n + r`` is animal ``a``'s round ``r``; the first ``trials``."""
        out = {}
        for key, rounds in self.rows.items():
            stacked = np.stack(rounds, axis=1)  # (animals, rounds, ...)
            out[key] = stacked.reshape(-1, *stacked.shape[2:])[:trials]
        return out


def _state(previous: np.ndarray, measured: np.ndarray, dt: float) -> np.ndarray:
    """The model's states (W, 6) from two consecutive tracked poses (softsim.cockroach.history.cockroach_state)."""
    from softsim.cockroach.history import cockroach_state

    return np.stack([cockroach_state(np.stack([p, m]), dt)[0] for p, m in zip(previous, measured, strict=True)])


class NoStimulation(CockroachGroup):
    def choose(self, k, now):
        W = self.plant.world_count
        return np.zeros(W, dtype=np.int64), np.full(W, NO_STIMULUS_UA), {}


class ContinuousStimulation(CockroachGroup):
    """Whenever the measured heading deviates from the corridor's by more than the threshold, the antenna that
    turns the animal back (contraversive: the left antenna turns it right); when the heading is within it and
    the animal stalls, the cerci; at the baseline's fixed current, whenever the limits allow."""

    def __init__(self, *args, settings: CockroachControllerConfig, **kwargs):
        super().__init__(*args, **kwargs)
        self.settings = settings

    def choose(self, k, now):
        s = self.settings
        m = self.trial["measured"]
        heading = np.array([math.remainder(h, 2 * math.pi) for h in m[-1][:, 2]])
        moved = np.linalg.norm(m[-1][:, :2] - m[-2][:, :2], axis=1) if len(m) > 1 else np.zeros(len(heading))
        codes = np.where(heading > s.continuous_threshold, 1, np.where(heading < -s.continuous_threshold, 2, 0))
        codes = np.where((codes == 0) & (moved < s.stall_distance), 3, codes)
        for a, schedule in enumerate(self.schedules):  # only what the limits allow now: no refusal
            if codes[a] and schedule.refusal(int(codes[a]), now) is not None:
                codes[a] = 0
        return codes.astype(np.int64), np.full(len(codes), s.continuous_amplitude), {}


class SamplingStimulation(CockroachGroup):
    """The generic controller per animal: the Neural ODE over the stimulation history (each animal's history
    kept across its trials), the corridor cost, the adaptive CBF on |y| <= half-width, candidates filtered by
    the stimulator's limits."""

    def __init__(self, *args, controllers, costs, models, tdev, **kwargs):
        super().__init__(*args, **kwargs)
        self.controllers, self.costs, self.models, self.tdev = controllers, costs, models, tdev

    def start(self):
        obs = super().start()
        for c, seed in zip(self.controllers, self.seeds, strict=True):
            c.reset(seed + self.round, initial_action=np.array([0.0, NO_STIMULUS_UA]))
        return obs

    def choose(self, k, now):
        W = len(self.controllers)
        codes, amps = np.zeros(W, dtype=np.int64), np.full(W, NO_STIMULUS_UA)
        extra = {key: np.zeros(W, dtype=bool) for key in ("intervened", "fallback")}
        extra.update({key: np.full(W, math.nan) for key in ("h", "mismatch", "prediction_error", "step_s")})
        for a, (c, cost) in enumerate(zip(self.controllers, self.costs, strict=True)):
            t0 = time.perf_counter()
            cost.set_origin(self.state[a, 0])
            c.sampler.category_filter = self.schedules[a].category_filter(now)
            u, record = c.step(self.state[a])
            codes[a], amps[a] = int(round(u[0])), float(u[1])
            extra["intervened"][a], extra["fallback"][a] = record.intervened, record.fallback
            extra["h"][a], extra["prediction_error"][a] = record.h_now, record.prediction_error
            extra["mismatch"][a] = getattr(c.safety_filter, "mismatch", math.nan)
            extra["step_s"][a] = time.perf_counter() - t0
        return codes, amps, extra

    def sent(self, commands):
        for model, u in zip(self.models, commands, strict=True):
            model.commit(u)
