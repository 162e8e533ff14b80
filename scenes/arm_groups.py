"""The arm scenes' controllers as trial-runner groups (:class:`scenes.trials.Group`): each one controller over
all trials of a batch of arms, with the records every arm scene keeps. :func:`scenes.arm_trials.simulate`
builds them.
"""

from __future__ import annotations

import math
import time

import numpy as np
import torch

from control.baselines import PID
from scenes.trials import Group
from softsim.arm.kernels import TENDON_COUNT

__all__ = ["BEND_DIM", "ArmGroup", "PIDGroup", "SamplingGroup"]

BEND_DIM = 2  # the controllers' inputs: the bending command (x, y), see scenes.arm_trials.tendon_directions


class ArmGroup(Group):
    """One controller's plants over all trials and the records every arm scene keeps."""

    def __init__(self, name, plant, safe_set, *, frames: list | None, node_metric=None):
        super().__init__(name, plant)
        self.safe_set = safe_set  # its h of the tip is the TSF
        self.frames = frames  # trial 0's rod per period (the first group only, when recording)
        self.node_metric = node_metric  # a task's function of every rod node, (W, N + 1, 3) -> (W,) [m]
        self.obs = None
        self.asf = []
        self.tip, self.observed, self.commands, self.tsf = [], [], [], []
        self.intervened, self.fallback, self.step_s, self.prediction_error = [], [], [], []
        self.mismatch, self.predicted, self.degraded = [], [], []

    def observe(self, k, obs) -> None:
        self.obs = obs
        tip = self.plant.node_positions()[:, -1].astype(np.float64)
        self.tip.append(tip)
        self.observed.append(obs[:, :3].copy())
        x = torch.as_tensor(np.asarray(tip[:, :2], dtype=np.float64))
        self.tsf.append(self.safe_set.h(x, step=torch.as_tensor(np.asarray(k))).numpy())
        if self.node_metric is not None:
            self.asf.append(np.asarray(self.node_metric(self.plant.node_positions().astype(np.float64))))
        if self.frames is not None:
            self.frames.append((self.plant.node_positions()[0], self.plant.tendon_tensions()[0]))

    def keep(self, spent, intervened, fallback, err, mismatch, predicted, degraded) -> None:
        """Keep one period's per-trial controller records."""
        self.degraded.append(np.asarray(degraded, dtype=bool))
        self.step_s.append(np.asarray(spent, dtype=np.float64))
        self.intervened.append(np.asarray(intervened, dtype=bool))
        self.fallback.append(np.asarray(fallback, dtype=bool))
        self.prediction_error.append(np.asarray(err, dtype=np.float64))
        self.mismatch.append(np.asarray(mismatch, dtype=np.float64))
        self.predicted.append(np.asarray(predicted, dtype=np.float64))

    def records(self) -> dict:
        """The records as arrays over (trial, period); docs in :func:`simulate`."""
        names = ("tip", "observed", "commands", "tsf", "intervened", "fallback", "step_s")
        names += ("prediction_error", "mismatch", "predicted", "degraded")
        if self.node_metric is not None:
            names += ("asf",)
        records = {name: np.stack(getattr(self, name), axis=1) for name in names}
        if hasattr(self.plant, "link_statistics"):
            records["link"] = self.plant.link_statistics()
        return records


class PIDGroup(ArmGroup):
    """The PID with feed-forward on the camera's tip (x, y), one per trial."""

    def __init__(
        self,
        name,
        plant,
        safe_set,
        *,
        frames,
        node_metric,
        trials,
        reference_xy,
        settings,
        limit,
        directions,
        common,
        horizon,
    ):
        super().__init__(name, plant, safe_set, frames=frames, node_metric=node_metric)
        kp, ki, kd = settings.pid_gains
        dt = plant.control_dt
        self.controllers = [
            PID(
                kp=kp,
                ki=ki,
                kd=kd,
                dt=dt,
                action_low=-limit,
                action_high=limit,
                measured_indices=np.arange(BEND_DIM),
                reference=reference_xy[1],
            )
            for _ in range(trials)
        ]
        self.reference_xy, self.feedforward_gain, self.limit = reference_xy, settings.pid_feedforward, limit
        self.directions, self.common, self.horizon = directions, common, horizon

    def plan(self, k, obs):
        feedforward = self.feedforward_gain * self.reference_xy[k + 1]
        actions, spent = [], []
        for c, z in zip(self.controllers, obs, strict=True):
            t0 = time.perf_counter()
            # The PID's limits leave room for the feed-forward, so that its anti-windup sees the real ones.
            c.action_low, c.action_high = -self.limit - feedforward, self.limit - feedforward
            c.set_reference(self.reference_xy[k + 1])
            u, _ = c.step(z[:2])  # the camera's tip (x, y)
            actions.append(self.directions @ (u + feedforward) + self.common)
            spent.append(time.perf_counter() - t0)
        trials = len(self.controllers)
        nan, no = np.full(trials, math.nan), np.zeros(trials, dtype=bool)
        self.keep(spent, no, no, nan, nan, np.full((trials, self.horizon, 2), math.nan), no)
        actions = np.array(actions)
        self.commands.append(actions)
        return actions


class SamplingGroup(ArmGroup):
    """The generic controller (with or without its CBF), one per trial, rolled out together."""

    def __init__(
        self,
        name,
        plant,
        safe_set,
        *,
        frames,
        node_metric,
        shared,
        controllers,
        observers,
        offsets,
        tdev,
        mapping,
        layout,
    ):
        super().__init__(name, plant, safe_set, frames=frames, node_metric=node_metric)
        self.layout = layout
        self.shared, self.controllers, self.observers = shared, controllers, observers
        self.views = [c.model for c in controllers]
        self.offsets, self.tdev = offsets, tdev
        self.directions, self.common = mapping

    def plan(self, k, obs):
        xs, Us, draw_s = [], [], []
        for w, (c, est) in enumerate(zip(self.controllers, self.observers, strict=True)):
            t0 = time.perf_counter()
            z = obs[w]
            x = est(z[list(self.layout.obs_position)], z[7 : 7 + TENDON_COUNT], c.predicted_next)
            c.safety_filter.innovation.measurement = est.compensated[self.layout.measured_xy]
            Us.append(c.sampler.draw().actions)
            xs.append(torch.as_tensor(x, dtype=torch.float32, device=self.tdev))
            draw_s.append(time.perf_counter() - t0)
        offsets = [est.offset for est in self.observers] if self.offsets else None
        share = self.shared.run(self.views, xs, Us, offsets) / len(self.controllers)
        actions, spent, intervened, fallback, err, mismatch, predicted, degraded = ([] for _ in range(8))
        for c, x, drawn in zip(self.controllers, xs, draw_s, strict=True):
            t0 = time.perf_counter()
            u, record = c.step(x)
            actions.append(self.directions @ u + self.common)
            spent.append(time.perf_counter() - t0 + drawn + share)
            intervened.append(record.intervened)
            fallback.append(record.fallback)
            err.append(record.prediction_error)
            mismatch.append(getattr(c.safety_filter, "mismatch", math.nan))
            degraded.append(bool(getattr(c.safety_filter, "degraded", False)))
            predicted.append(c.mapping.predictions[record.chosen_index, :, :2].double().cpu().numpy())
        self.keep(spent, intervened, fallback, err, mismatch, predicted, degraded)
        actions = np.array(actions)
        self.commands.append(actions)
        return actions
