"""The simulator as the model: a :class:`control.dynamics.DynamicsModel` that rolls candidates out in Warp.

:class:`ArmOracle` answers ``rollout(x0, U)`` for one world of an :class:`softsim.arm.plant.ArmPlant` by
running the rod itself: K worlds are cloned from that world's *full* rod state (node positions and
velocities, frames, angular velocities, capstans and tensions: everything the lab state leaves out),
each applies its own input sequence, and every predicted step is reported as the lab state of the arm's
learned model (``softsim.arm.datagen.STATE_MAP``: tip position, backward-difference tip velocity, capstan
angles). With the plant's own parameters, substeps and solver, a candidate's prediction is what stepping
the plant with that input sequence gives, so the oracle is the exact-model baseline the learned model is
measured against.

Copies go through ``wp.to_torch`` views of the Warp arrays (no host round trip on CUDA): the clone is a
broadcast copy from the plant's world into the K rollout worlds, and the predictions are gathered from the
rollout state into one torch tensor.
"""

from __future__ import annotations

import numpy as np
import torch

from softsim.arm.kernels import TENDON_COUNT
from softsim.arm.model import Model
from softsim.arm.solver import Solver
from softsim.device import warp

__all__ = ["ArmOracle"]

#: The lab state the oracle predicts (the arm's model state, softsim.arm.datagen.STATE_NAMES order).
STATE_DIM = 3 + 3 + TENDON_COUNT


class ArmOracle:
    """Exact predictions for world ``world`` of an arm plant, by simulation.

    Args:
        plant: the :class:`softsim.arm.plant.ArmPlant` whose world is predicted; the oracle reads its
            current ``state`` at every :meth:`rollout` (the ``x0`` passed in is not needed: the full rod
            state the lab state leaves out comes from the plant).
        world: index of the predicted world in the plant, ``0 <= world < plant.world_count``.
        samples: K, the number of candidate sequences rolled out together (one Warp world each).

    Attributes:
        state_dim: 10 (tip position [m], tip velocity [m/s], 4 capstan angles [rad]).
        action_dim: 4 (capstan angle commands [rad]).
        dt: the plant's control period [s].

    Raises:
        ValueError: if ``world`` or ``samples`` is out of range.
    """

    def __init__(self, plant, *, world: int = 0, samples: int):
        if isinstance(world, bool) or not isinstance(world, int | np.integer) or not 0 <= world < plant.world_count:
            raise ValueError(f"world = {world!r} is outside the allowed range [0, {plant.world_count - 1}]")
        if isinstance(samples, bool) or not isinstance(samples, int | np.integer) or samples < 1:
            raise ValueError(f"samples = {samples!r} must be an integer >= 1")
        self.plant = plant
        self.world = int(world)
        self.samples = int(samples)
        self.state_dim = STATE_DIM
        self.action_dim = TENDON_COUNT
        self.dt = plant.control_dt
        source = plant.model
        # The predicted world's parameters, shared by the K rollout worlds (entry w % P, as the kernels read).
        overrides = {name: values[self.world % values.shape[0]] for name, values in source.per_world.items()}
        self.model = Model.from_config(plant.config, world_count=self.samples, device=source.device, **overrides)
        self.solver = Solver(self.model)
        self._control = self.model.control()
        self._states = (self.model.state(), self.model.state())
        self._limit = float(plant.config.capstan_angle_limit)

    def _clone_world(self, target) -> None:
        """Broadcast the plant world's full rod state into every rollout world of ``target``."""
        wp = warp()
        source = self.plant.state
        for name, dst in target.arrays().items():
            src = wp.to_torch(getattr(source, name))[self.world]
            wp.to_torch(dst).copy_(src.expand(self.samples, *src.shape))

    def rollout(self, x0, U) -> torch.Tensor:
        """Simulate K input sequences from the plant world's current state.

        Args:
            x0: ``(K, n)`` the controller's view of the current state; only its shape is checked (the
                simulation starts from the plant's true full state).
            U: ``(K, H, 4)`` capstan commands [rad], within ``+-capstan_angle_limit``.

        Returns:
            ``(K, H, 10)`` tensor on ``U``'s device and in its dtype: ``X[:, k]`` is the lab state after
            holding ``U[:, k]`` for one control period. A world whose simulation diverges reports NaN from
            that step on (SBMPC scores a non-finite prediction as infinitely costly).

        Raises:
            ValueError: on shapes other than these, or a command that is not finite or out of range.
        """
        wp = warp()
        K = self.samples
        U = torch.as_tensor(U)
        if U.ndim != 3 or U.shape[0] != K or U.shape[2] != self.action_dim:
            raise ValueError(f"U must have shape ({K}, H, {self.action_dim}), got {tuple(U.shape)}")
        if tuple(torch.as_tensor(x0).shape) != (K, self.state_dim):
            raise ValueError(f"x0 must have shape ({K}, {self.state_dim}), got {tuple(torch.as_tensor(x0).shape)}")
        bad = ~torch.isfinite(U) | (U.abs() > self._limit)
        if bool(bad.any()):
            k, h, j = (int(i) for i in torch.nonzero(bad)[0])
            raise ValueError(
                f"U[{k}, {h}, {j}] = {float(U[k, h, j])!r} rad is outside the allowed range "
                f"[{-self._limit}, {self._limit}] rad"
            )
        H = U.shape[1]
        current, following = self._states
        self._clone_world(current)
        command = wp.to_torch(self._control.capstan_angle_command)
        tip = wp.to_torch(self.plant.state.node_position)[self.world, -1].to(torch.float64)
        previous = tip.expand(K, 3)
        X = torch.empty((K, H, self.state_dim), dtype=torch.float64, device=command.device)
        for k in range(H):
            command.copy_(U[:, k].to(command))
            self.solver.step(self.model, current, following, self._control, self.plant.sim_dt, self.plant.substeps)
            current, following = following, current
            position = wp.to_torch(current.node_position)[:, -1]
            X[:, k, 0:3] = position
            X[:, k, 3:6] = (position - previous) / self.dt
            X[:, k, 6:] = wp.to_torch(current.capstan_angle)
            previous = position.clone()
        self._states = (current, following)
        dtype = U.dtype if U.dtype.is_floating_point else torch.float32
        return X.to(device=U.device, dtype=dtype)
