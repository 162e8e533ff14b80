"""What the fish scenes' trials run on (:data:`PLANTS`): softsim's batched fish, each fish behind its emulated
STM32 and radio, or the lab twin behind the same, with one interface for the groups of :mod:`scenes.fish_groups`.

Each plant gives the observation the controllers see (``reset() -> obs``, ``step(u) -> obs``, (W, 9) in
softsim's fish spec), and the truth the scene measures: the head centre's pose (:meth:`pose`) and the
outline's points (:meth:`body_points`, (W, 5, 2): nose, servo joint, joint 1, joint 2, trailing edge).

On ``sim`` the observation is the truth: the scene's camera (:class:`scenes.fish_settings.FishTrialConfig`:
noise, latency, the speed's noise) acts on it in the groups. Through the bridge the observation is the lab's
already (the overhead tracker's position, the IMU's heading and yaw rate from the radio's telemetry, the speed
from successive positions; :mod:`bridges.fish_plant`), so the groups add nothing: on ``emulator`` the
tracker has the scene's camera noise and latency and the trial's drawn fish is softsim's fish behind the
device; on ``twin`` the fish, the tank camera and its lost frames are the twin's
(:class:`bridges.twins.fish.FishTwin` in the scene's tank, :func:`bridges.twins.fish.twin_in_tank`), so the
trial's draws and the scene's camera give way to it (a setting of them other than the default is refused,
:func:`check_options`).
"""

from __future__ import annotations

import numpy as np

from scenes.fish_settings import FishTrialConfig
from scenes.trials import PLANTS, BridgedView, PlantView, check_plant, refuse_options, stream_seed

__all__ = ["PLANTS", "BridgedFish", "SimFish", "check_options", "make_plant"]

_REFUSED = {
    "emulator": (
        ("speed_noise",),
        "the host estimates the speed from the tracker's successive positions (bridges.fish_plant)",
    ),
    "twin": (
        ("spread", "camera_noise", "camera_latency", "speed_noise"),
        "the twin has its own fish and tank camera (2 mm, 40 ms, 1 % lost frames; bridges.twins.fish)",
    ),
}


def check_options(plant: str, trial_config: FishTrialConfig) -> None:
    """A one-line ValueError for an unknown plant or a trial setting it cannot honour (module docstring)."""
    check_plant(plant, PLANTS)
    refuse_options(plant, trial_config, _REFUSED)


class SimFish(PlantView):
    """softsim's batched fish (:class:`softsim.fish.FishPlant`): its observation is the truth."""

    scene_camera = True
    """The scene's camera and speed noise act on the observation (in the groups)."""

    def pose(self, obs: np.ndarray) -> np.ndarray:
        """The head centre and heading (W, 3) [m, m, rad]."""
        return obs[:, :3].astype(np.float64)

    def body_points(self) -> np.ndarray:
        """The outline's points (W, 5, 2) [m]."""
        from softsim.fish.observe import body_kinematics

        return body_kinematics(self.plant.model, self.plant.state)["body_points"]


class BridgedFish(BridgedView):
    """Fish behind their emulated STM32s (:class:`bridges.fish_plant.EmulatedFishPlant`): the observation is
    the host's, the truth the fish's own behind the devices."""

    scene_camera = False
    """The observation is the lab's already: the groups add no camera of their own."""

    def pose(self, obs: np.ndarray) -> np.ndarray:
        """The fish's true head centre and heading (W, 3) at the period's end (not the tracker's)."""
        return self.plant.truth()[:, :3].astype(np.float64)

    def body_points(self) -> np.ndarray:
        """The outline's points (W, 5, 2) [m] of the fish behind the devices."""
        from softsim.fish.observe import body_kinematics

        out = []
        for fish in self.plant.fish:
            if hasattr(fish, "body_points"):  # the twin
                out.append(fish.body_points())
            else:
                out.append(body_kinematics(fish.model, fish.state)["body_points"][0])
        return np.stack(out)


def make_plant(
    kind: str,
    config,
    trial_config: FishTrialConfig,
    *,
    trials: int,
    first: int,
    seed: int,
    control_dt: float,
    device: str,
    parameters: dict,
):
    """One controller's batch of fish, a world per trial: ``(plant, camera latency [s])``.

    Args:
        kind: one of :data:`PLANTS`.
        config: the scene's fish and tank (``task.fish_config()``).
        trial_config: the trials' sensing.
        trials, first: worlds, and the index of the first in the whole run (its seeds).
        seed: the run's seed (trial i's plant: stream ``(3, i)`` on ``sim``, world i of stream ``(3,)``
            through the bridge).
        control_dt: the control period [s].
        device: the Warp device (softsim's fish).
        parameters: the trials' drawn fish, stacked (``sim`` and ``emulator``).

    Returns:
        The plant (:class:`SimFish` or :class:`BridgedFish`) and the latency of the position it observes [s].
    """
    check_options(kind, trial_config)
    if kind == "sim":
        from softsim.fish.plant import FishPlant

        seeds = [(stream_seed(seed, 3, i),) for i in range(first, first + trials)]
        plant = FishPlant(config, world_count=trials, device=device, seed=seeds, control_dt=control_dt, **parameters)
        return SimFish(plant), trial_config.camera_latency
    from bridges.fish_plant import EmulatedFishPlant, TankCamera

    common = {"world_count": trials, "seed": stream_seed(seed, 3), "control_dt": control_dt, "first_world": first}
    if kind == "twin":
        from bridges.twins.fish import twin_in_tank

        twin = twin_in_tank(config)
        return BridgedFish(EmulatedFishPlant(twin=twin, **common)), twin.camera_latency
    camera = TankCamera(noise_std=trial_config.camera_noise, latency=trial_config.camera_latency)
    plant = EmulatedFishPlant(config, parameters=parameters, camera=camera, **common)
    return BridgedFish(plant), trial_config.camera_latency
