"""What the cockroach scenes' animals are (:data:`PLANTS`): softsim's batched cockroaches, each behind its
emulated stimulator backpack, or the lab twin behind the same, with one interface for the groups of
:mod:`scenes.cockroach_groups`.

Each plant gives the observation the controllers see (``reset()``, ``step(u)``, ``pick_up()`` -> (W, 3): x, y,
unwrapped heading) and the truth the scene measures (:meth:`pose`, the habituation gain :meth:`gain`, the
stance foot :meth:`stance_foot`).

On ``sim`` the observation is the truth: the scene's tracker noise (:class:`scenes.cockroach_settings.
CockroachTrialConfig`) acts on it in the groups. Through the bridge the observation is the overhead tracker's
stream already (:mod:`bridges.backpack_plant`: every train through the authenticated bridge and the
stimulator's limits), so the groups add nothing: on ``emulator`` the tracker has the scene's noise and the
animals are the trial's drawn softsim animals behind the devices; on ``twin`` the animal, its arena and the
camera are the twin's (:class:`bridges.twins.cockroach.CockroachTwin` in its 1.5 x 1.0 m arena, placed so
that the corridor lies in it, :func:`twin_arena`), so the draws and the scene's tracker give way to it (a
setting of them other than the default is refused, :func:`check_options`).

Between an animal's trials a lab picks it up and sets it down at the start: softsim's plant does it at once
(``CockroachPlant.pick_up``); through the bridge the animal is set down and the trial starts one control
period later, when the tracker has it there (:meth:`bridges.backpack_plant.EmulatedBackpackPlant.pick_up`).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from scenes.cockroach_settings import CockroachTrialConfig
from scenes.trials import PLANTS, BridgedView, PlantView, check_plant, refuse_options

__all__ = ["ARENA_MARGIN", "PLANTS", "BridgedAnimals", "SimAnimals", "check_options", "make_plant", "twin_arena"]

ARENA_MARGIN = 0.25
"""Room the twin's arena leaves behind the start and beyond the target [m] (at least) [choice]."""

_REFUSED = {
    "twin": (
        ("camera_noise", "heading_noise", "responders_only", "habituation_rate"),
        "the twin has its own animal and tracker (its response and habituation law; 1 mm, 1.5 deg, 50 ms, "
        "1 % lost frames; bridges.twins.cockroach)",
    ),
}


def check_options(plant: str, trial_config: CockroachTrialConfig, task=None) -> None:
    """A one-line ValueError for an unknown plant, a trial setting it cannot honour, or (with ``task``) a
    corridor the twin's arena cannot hold (module docstring)."""
    check_plant(plant, PLANTS)
    refuse_options(plant, trial_config, _REFUSED)
    if plant == "twin" and task is not None:
        twin_arena(task)


def twin_arena(task, twin=None):
    """The twin (default :class:`bridges.twins.cockroach.CockroachTwin`) with its arena moved so that the
    task's start (the origin, facing +x) lies :data:`ARENA_MARGIN` from its back wall, on its centreline.

    Raises:
        ValueError: the corridor to ``task.target`` and :data:`ARENA_MARGIN` beyond does not fit in the arena.
    """
    from bridges.twins.cockroach import CockroachTwin

    twin = twin if twin is not None else CockroachTwin()
    x0, x1, y0, y1 = twin.arena_bounds
    length, width = x1 - x0, y1 - y0
    if task.target + 2 * ARENA_MARGIN > length + 1e-12 or 2 * task.half_width + 2 * ARENA_MARGIN > width + 1e-12:
        raise ValueError(
            f"the twin's {length:g} x {width:g} m arena cannot hold a corridor of {task.target:g} m x "
            f"+-{task.half_width:g} m with {ARENA_MARGIN} m to spare round it "
            f"(target <= {length - 2 * ARENA_MARGIN:g} m)"
        )
    bounds = (-ARENA_MARGIN, length - ARENA_MARGIN, -0.5 * width, 0.5 * width)
    return dataclasses.replace(twin, arena_bounds=bounds, initial_pose=(0.0, 0.0, 0.0))


class SimAnimals(PlantView):
    """softsim's batched cockroaches (:class:`softsim.cockroach.CockroachPlant`): the observation is the truth."""

    scene_camera = True
    """The scene's tracker noise acts on the observation (in the groups)."""

    def pick_up(self) -> np.ndarray:
        return self.plant.pick_up()

    def pose(self, obs: np.ndarray) -> np.ndarray:
        """The true pose (W, 3) [m, m, rad]."""
        return obs.astype(np.float64).copy()

    def gain(self) -> np.ndarray:
        """Each animal's true habituation gain (W,)."""
        return self.plant.state_0.gain.numpy().astype(np.float64)

    def stance_foot(self):
        """Animal 0's stance foot (2,) [m] (the legged template), or None (the averaged one)."""
        foot = self.plant.state_0.foot_position
        return None if foot is None else foot.numpy()[0].astype(np.float64)


class BridgedAnimals(BridgedView):
    """Animals behind their emulated backpacks (:class:`bridges.backpack_plant.EmulatedBackpackPlant`): the
    observation is the host's tracker, the truth the animals' own behind the devices."""

    scene_camera = False
    """The observation is the lab's already: the groups add no tracker noise of their own."""

    def __init__(self, plant):
        super().__init__(plant)
        self.current_step_ua = plant.current_step_ua

    def step(self, u) -> np.ndarray:
        """``u`` (W, 2) with each current rounded to the stimulator's step (whole uA), as a lab's host sends it
        (the bridge refuses any other); the limits are the groups' schedules' and the bridge's."""
        u = np.array(u, dtype=np.float64)
        u[:, 1] = self.current_step_ua * np.floor(u[:, 1] / self.current_step_ua + 0.5)
        return self.plant.step(u)

    def pick_up(self) -> np.ndarray:
        return self.plant.pick_up()

    def pose(self, obs: np.ndarray) -> np.ndarray:
        """The animals' true pose (W, 3) now (not the tracker's)."""
        return self.plant.truth().astype(np.float64)

    def gain(self) -> np.ndarray:
        """Each animal's true habituation gain (W,): softsim's state, or the twin's ``g = 1 / (1 + kappa h)``."""
        out = []
        for animal in self.plant.animals:
            if hasattr(animal, "trace"):  # the twin
                out.append(animal.twin.gain(animal.trace))
            else:
                out.append(float(animal.state_0.gain.numpy()[0]))
        return np.array(out, dtype=np.float64)

    def stance_foot(self):
        """Animal 0's stance foot (2,) [m] for softsim's legged template; None for the twin (a rigid body)."""
        animal = self.plant.animals[0]
        foot = getattr(getattr(animal, "state_0", None), "foot_position", None)
        return None if foot is None else foot.numpy()[0].astype(np.float64)


def make_plant(kind: str, task, trial_config: CockroachTrialConfig, *, animals: int, seed: int, device, parameters):
    """One controller's batch of animals, a world per animal (:class:`SimAnimals` or :class:`BridgedAnimals`).

    Args:
        kind: one of :data:`PLANTS`.
        task: the scene's task (the corridor; the twin's arena is placed round it).
        trial_config: the trials' tracker.
        animals: worlds.
        seed: the plants' seed (softsim's animals' noise; the bridged rigs' worlds).
        device: the Warp device (softsim's animals).
        parameters: the animals' drawn random effects, stacked (``sim`` and ``emulator``).
    """
    check_options(kind, trial_config, task)
    if kind == "sim":
        from softsim.cockroach import CockroachConfig, CockroachPlant

        plant = CockroachPlant(
            CockroachConfig(), world_count=animals, device=device, seed=seed, control_dt=task.control_dt, **parameters
        )
        return SimAnimals(plant)
    from bridges.arena_camera import ArenaCamera
    from bridges.backpack_plant import EmulatedBackpackPlant

    # every device and its host share one HMAC key drawn from the seed: a test key, as the tests' TEST_KEY
    key = np.random.default_rng([seed, 5]).bytes(32)
    common = {"world_count": animals, "seed": seed, "control_dt": task.control_dt, "key": key}
    if kind == "twin":
        return BridgedAnimals(EmulatedBackpackPlant(twin=twin_arena(task), **common))
    camera = ArenaCamera(noise_std=trial_config.camera_noise, heading_noise_std=trial_config.heading_noise)
    return BridgedAnimals(EmulatedBackpackPlant(parameters=parameters, camera=camera, **common))
