"""The fish scenes' controllers as trial-runner groups (:class:`scenes.trials.Group`), each one controller over
all trials of a batch of fish, with the records every fish scene keeps; :func:`scenes.fish_trials.simulate`
builds them.
"""

from __future__ import annotations

import math
import time
from collections import deque

import numpy as np
import torch

from control.baselines import PID
from scenes.fish_guidance import directions
from scenes.trials import Group

__all__ = ["HEADING_LIMIT", "STEADY_SPEED", "FishGroup", "PIDGroup", "SamplingGroup"]

HEADING_LIMIT = math.radians(30.0)
"""The bias range of the servo (softsim.fish.observe.ACT_SPEC)."""


class _Camera:
    """The tank camera of every trial of a group: noisy positions, late by ``delay`` periods; each trial its
    own noise stream."""

    def __init__(self, seeds, noise: float, speed_noise: float, delay: int):
        self.rngs = [np.random.default_rng(s) for s in seeds]
        self.noise, self.speed_noise, self.delay = noise, speed_noise, delay
        self.frames: deque = deque(maxlen=delay + 1)

    def __call__(self, obs) -> tuple[np.ndarray, np.ndarray]:
        """(late noisy positions (W, 2), noisy speeds (W,)) of observations (W, 9)."""
        noise = np.array([rng.normal(0.0, 1.0, 3) for rng in self.rngs])
        self.frames.append(obs[:, :2] + self.noise * noise[:, :2])
        return self.frames[0].copy(), obs[:, 3] + self.speed_noise * noise[:, 2]


class FishGroup(Group):
    """One controller's fish over all trials and the records every fish scene keeps; ``plant`` is one of
    :mod:`scenes.fish_plants` (the observation the controller sees, the truth the records keep)."""

    def __init__(self, name, plant, task, camera, guide, *, frames: list | None):
        super().__init__(name, plant)
        self.task, self.camera, self.guide, self.frames = task, camera, guide, frames
        self.pose, self.body, self.observed, self.commands = [], [], [], []
        self.clearance: dict[str, list] = {}
        self.intervened, self.fallback, self.step_s, self.prediction_error = [], [], [], []
        self.mismatch, self.h, self.reference = [], [], []

    def start(self):
        obs = super().start()
        self.guide.reset(obs[:, :2])
        return obs

    def observe(self, k, obs) -> None:
        body = self.plant.body_points()  # the truth (scenes.fish_plants), whatever the plant observes
        self.pose.append(self.plant.pose(obs))
        self.body.append(body)
        for key, value in self.task.clearances(body).items():
            self.clearance.setdefault(key, []).append(np.asarray(value, dtype=np.float64))
        self.z, self.speed = self.camera(obs)
        self.imu = obs[:, 5:7].astype(np.float64)  # yaw [rad], gyro z [rad/s]
        self.observed.append(self.z.copy())
        if self.frames is not None:
            self.frames.append(body[0])

    def keep(self, spent, intervened, fallback, err, mismatch, h) -> None:
        self.mismatch.append(np.asarray(mismatch, dtype=np.float64))
        self.h.append(np.asarray(h, dtype=np.float64))
        self.step_s.append(np.asarray(spent, dtype=np.float64))
        self.intervened.append(np.asarray(intervened, dtype=bool))
        self.fallback.append(np.asarray(fallback, dtype=bool))
        self.prediction_error.append(np.asarray(err, dtype=np.float64))

    def records(self) -> dict:
        names = ("pose", "body", "observed", "commands", "intervened", "fallback", "step_s", "prediction_error")
        names += ("mismatch", "h", "reference")
        out = {name: np.stack(getattr(self, name), axis=1) for name in names}
        for key, values in self.clearance.items():
            out[f"clearance_{key}"] = np.stack(values, axis=1)
        return out


STEADY_SPEED = ((0.75, 1.0, 1.5, 2.0, 2.25, 2.5, 2.75, 3.0), (0.090, 0.139, 0.264, 0.322, 0.334, 0.341, 0.345, 0.348))
"""The default fish's steady speed [m/s] against the frequency [Hz] at A = 25 deg, b = 0 (docs/fish.md's
table): the PIDs' feed-forward from the reference's speed to the frequency. [measured]"""


class PIDGroup(FishGroup):
    """Line-of-sight guidance with a PID on the heading error (the bias) towards the guidance's aim (a path's
    point ``pid_lookahead`` ahead, or the target), and the frequency from the reference's speed
    (:data:`STEADY_SPEED`) with a proportional term on the speed error, plus, for a target, one on how far it
    lies ahead along the fish's heading; the amplitude at its limit. ``anti_windup``: conditional integration."""

    def __init__(self, name, plant, task, camera, guide, *, frames, trials, settings, anti_windup):
        super().__init__(name, plant, task, camera, guide, frames=frames)
        kp, ki, kd = settings.heading_gains
        self.pids = [
            PID(
                kp=kp,
                ki=ki,
                kd=kd,
                dt=plant.control_dt,
                action_low=-HEADING_LIMIT,
                action_high=HEADING_LIMIT,
                measured_indices=[0],
                reference=[0.0],
                anti_windup=anti_windup,
            )
            for _ in range(trials)
        ]
        self.settings = settings

    def plan(self, k, obs):
        s = self.settings
        t0 = time.perf_counter()
        points, speeds = self.guide.ahead(k, self.z)  # the PID sees the camera's (late) position
        aims = self.guide.aim(s.pid_lookahead)
        guided = (time.perf_counter() - t0) / len(self.pids)
        self.reference.append(aims.copy())
        feedforward = np.interp(speeds[:, 0], STEADY_SPEED[1], STEADY_SPEED[0])
        actions, spent = [], []
        for w, pid in enumerate(self.pids):
            t0 = time.perf_counter()
            d = aims[w] - self.z[w]
            error = math.remainder(math.atan2(d[1], d[0]) - self.imu[w, 0], 2 * math.pi)
            bias, _ = pid.step([error])  # e = 0 - error: a heading error to the left (ccw) gives a negative bias
            frequency = feedforward[w] + s.pid_speed_gain * (speeds[w, 0] - self.speed[w])
            if self.guide.timed:  # catch up with a target that lies further ahead than pid_lead
                ahead = d[0] * math.cos(self.imu[w, 0]) + d[1] * math.sin(self.imu[w, 0])
                frequency += s.speed_gain * (ahead - s.pid_lead)
            frequency = float(np.clip(frequency, 0.5, 3.0))
            actions.append([s.amplitude_limit, frequency, float(bias[0])])
            spent.append(time.perf_counter() - t0 + guided)
        n = len(self.pids)
        no = np.zeros(n, dtype=bool)
        nan = np.full(n, math.nan)
        self.keep(spent, no, no, nan, nan, nan)
        actions = np.array(actions)
        self.commands.append(actions)
        return actions


class SamplingGroup(FishGroup):
    """The generic controller (with or without its CBF) per trial, the trials' candidates rolled out together."""

    def __init__(
        self, name, plant, task, camera, guide, *, frames, shared, controllers, costs, observers, tdev, heading_average
    ):
        super().__init__(name, plant, task, camera, guide, frames=frames)
        self.headings: deque = deque(maxlen=heading_average)
        self.shared, self.controllers, self.observers, self.tdev = shared, controllers, observers, tdev
        self.costs = costs  # each trial's cost, its reference set each period
        self.views = [c.model for c in controllers]

    def plan(self, k, obs):
        xs, Us, drawn_s, estimates = [], [], [], []
        t0 = time.perf_counter()
        self.headings.append(np.column_stack([np.cos(self.imu[:, 0]), np.sin(self.imu[:, 0])]))
        heading = np.mean(self.headings, axis=0)
        heading /= np.linalg.norm(heading, axis=1, keepdims=True)
        for w, (c, est) in enumerate(zip(self.controllers, self.observers, strict=True)):
            direct = [heading[w, 0], heading[w, 1], self.speed[w], self.imu[w, 1]]
            estimates.append(est(self.z[w], direct, c.predicted_next))
            c.safety_filter.innovation.measurement = est.compensated
        estimates = np.array(estimates)
        points, speeds = self.guide.ahead(k, estimates[:, :2])  # the controllers see their estimates
        self.reference.append(points[:, 0].copy())
        reference = np.zeros((*points.shape[:2], estimates.shape[1]))
        reference[..., :2] = points
        reference[..., 2:4] = directions(np.concatenate([estimates[:, None, :2], points], axis=1))[:, 1:]
        reference[..., 4] = speeds
        guided = (time.perf_counter() - t0) / len(self.controllers)
        for w, c in enumerate(self.controllers):
            t0 = time.perf_counter()
            self.costs[w].set_reference(reference[w])
            Us.append(c.sampler.draw().actions)
            xs.append(torch.as_tensor(estimates[w], dtype=torch.float32, device=self.tdev))
            drawn_s.append(time.perf_counter() - t0 + guided)
        offsets = [est.offset for est in self.observers] if self.observers[0].offset_gain > 0 else None
        share = self.shared.run(self.views, xs, Us, offsets) / len(self.controllers)
        actions, spent, intervened, fallback, err, mismatch, h = [], [], [], [], [], [], []
        for c, x, drawn in zip(self.controllers, xs, drawn_s, strict=True):
            t0 = time.perf_counter()
            u, record = c.step(x)
            actions.append(u)
            spent.append(time.perf_counter() - t0 + drawn + share)
            intervened.append(record.intervened)
            fallback.append(record.fallback)
            err.append(record.prediction_error)
            mismatch.append(getattr(c.safety_filter, "mismatch", math.nan))
            h.append(record.h_now)
        self.keep(spent, intervened, fallback, err, mismatch, h)
        actions = np.array(actions)
        self.commands.append(actions)
        return actions
