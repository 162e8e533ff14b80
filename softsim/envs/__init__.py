"""Gymnasium environments over softsim's batched plants (install with ``pip install 'softsim[envs]'``).

Importing this package registers three ids, each with a one-world ``entry_point`` and a batched
``vector_entry_point``:

- ``softsim/Arm-v0``: :class:`ArmReachEnv` / :class:`ArmReachVectorEnv` (the tip reaches a target),
- ``softsim/Fish-v0``: :class:`FishWaypointEnv` / :class:`FishWaypointVectorEnv` (swim through waypoints),
- ``softsim/Cockroach-v0``: :class:`CockroachCorridorEnv` / :class:`CockroachCorridorVectorEnv` (walk
  along a corridor).

``gymnasium.make("softsim/Arm-v0")`` builds a one-world env, and
``gymnasium.make_vec("softsim/Arm-v0", num_envs=N, vectorization_mode="vector_entry_point")`` one plant of
N worlds behind a ``VectorEnv`` (autoreset ``NEXT_STEP``). docs/envs.md has the observation layouts,
rewards, seeding and throughput.
"""

try:
    import gymnasium
except ModuleNotFoundError as err:
    if err.name != "gymnasium":
        raise
    raise ModuleNotFoundError("softsim.envs needs gymnasium: pip install 'softsim[envs]'", name=err.name) from None

from softsim.envs.arm import ArmReach, ArmReachEnv, ArmReachVectorEnv
from softsim.envs.cockroach import CockroachCorridor, CockroachCorridorEnv, CockroachCorridorVectorEnv
from softsim.envs.core import RENDER_MODES, SoftsimEnv, SoftsimVectorEnv
from softsim.envs.fish import FishWaypointEnv, FishWaypoints, FishWaypointVectorEnv
from softsim.envs.task import Task

ENV_IDS = {
    "softsim/Arm-v0": ("softsim.envs.arm:ArmReachEnv", "softsim.envs.arm:ArmReachVectorEnv"),
    "softsim/Fish-v0": ("softsim.envs.fish:FishWaypointEnv", "softsim.envs.fish:FishWaypointVectorEnv"),
    "softsim/Cockroach-v0": (
        "softsim.envs.cockroach:CockroachCorridorEnv",
        "softsim.envs.cockroach:CockroachCorridorVectorEnv",
    ),
}
"""Registered id -> (entry_point, vector_entry_point)."""

for _id, (_single, _vector) in ENV_IDS.items():
    if _id not in gymnasium.registry:  # importing twice (e.g. after importlib.reload) registers once
        gymnasium.register(id=_id, entry_point=_single, vector_entry_point=_vector)

__all__ = [
    "ENV_IDS",
    "RENDER_MODES",
    "ArmReach",
    "ArmReachEnv",
    "ArmReachVectorEnv",
    "CockroachCorridor",
    "CockroachCorridorEnv",
    "CockroachCorridorVectorEnv",
    "FishWaypointEnv",
    "FishWaypointVectorEnv",
    "FishWaypoints",
    "SoftsimEnv",
    "SoftsimVectorEnv",
    "Task",
]
