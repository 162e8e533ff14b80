"""Model, State and Control of the tendon arm (DESIGN.md "Model / State / Control / Solver")."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from softsim.arm.config import RodArmConfig
from softsim.arm.kernels import TENDON_COUNT, RodParams
from softsim.device import resolve_device, warp
from softsim.params import per_world
from softsim.tensors import is_tensor, write

#: Parameters that may vary per world, with unit and allowed range; ``Model.from_config`` accepts each as
#: a scalar or an array of shape (world_count,) (tendon_slack: (4,) or (world_count, 4)).
PER_WORLD = {
    "youngs_modulus": ("Pa", 0.0),
    "density": ("kg/m^3", 0.0),
    "damping_constant": ("1/s", None),
    "tendon_stiffness": ("N/m", 0.0),
    "tendon_pretension": ("N", None),
    "tendon_slack": ("m", None),
}


@dataclass
class State:
    """Rod state at one instant; every array has a leading world axis."""

    node_position: object
    """Node positions [m], shape (world_count, element_count + 1), vec3d (float64), lab frame."""
    node_velocity: object
    """Node velocities [m/s], shape (world_count, element_count + 1), vec3, lab frame."""
    element_orientation: object
    """Element frames, shape (world_count, element_count), quatd (float64; x, y, z, w), material -> lab."""
    element_angular_velocity: object
    """Element angular velocities [rad/s], shape (world_count, element_count), vec3, material frame."""
    capstan_angle: object
    """Capstan angles theta_k [rad], shape (world_count, 4)."""
    capstan_rate: object
    """Capstan rates [rad/s], shape (world_count, 4)."""
    tendon_tension: object
    """Tendon tensions T_k of the last step [N], shape (world_count, 4)."""

    def arrays(self) -> dict:
        return dict(vars(self))

    def assign(self, other: State) -> None:
        """Copy ``other`` into this state's arrays."""
        wp = warp()
        for name, arr in self.arrays().items():
            wp.copy(arr, getattr(other, name))

    def numpy(self) -> dict[str, np.ndarray]:
        """Host copies of every array."""
        return {name: arr.numpy() for name, arr in self.arrays().items()}


@dataclass
class Control:
    """Inputs of one step; every array has a leading world axis."""

    capstan_angle_command: object
    """Commanded capstan angles [rad], shape (world_count, 4); the steppers track them."""
    tip_force: object
    """External force on the tip node [N], shape (world_count,), vec3, lab frame (validation loads)."""
    tip_couple: object
    """External couple on the tip element [N m], shape (world_count,), vec3, lab frame."""


class Model:
    """Static parameters of a batch of ``world_count`` arms on one device.

    Build with :meth:`from_config`. Geometry (element count, rest lengths, tendon routing) is shared by all
    worlds; the parameters in :data:`PER_WORLD` may differ per world (domain randomisation).
    """

    def __init__(
        self,
        config: RodArmConfig,
        world_count: int,
        device: str,
        params: RodParams,
        per_world_values: dict[str, np.ndarray],
    ):
        self.config = config
        self.world_count = world_count
        self.device = device
        self.params = params
        self.per_world = per_world_values
        self.element_count = config.element_count
        self.node_count = config.element_count + 1

    @classmethod
    def from_config(
        cls,
        config: RodArmConfig | None = None,
        *,
        world_count: int = 1,
        device: str | None = None,
        **overrides,
    ) -> Model:
        """Allocate the model on a device.

        Args:
            config: the arm; ``RodArmConfig()`` by default.
            world_count: number of independent arms simulated together.
            device: Warp device (see :func:`softsim.device.resolve_device`).
            **overrides: per-world values of the parameters in :data:`PER_WORLD`, each a scalar or an
                array with leading axis 1 or world_count.

        Raises:
            ValueError: unknown override, wrong shape, or a value outside its range.
        """
        config = config or RodArmConfig()
        if not isinstance(world_count, int) or world_count < 1:
            raise ValueError(f"world_count = {world_count!r} must be an integer >= 1")
        unknown = set(overrides) - set(PER_WORLD)
        if unknown:
            raise ValueError(f"unknown per-world parameter(s) {sorted(unknown)}; known: {sorted(PER_WORLD)}")
        wp = warp()
        device = resolve_device(device)

        def pw(name, default, trailing=()):
            unit, low = PER_WORLD[name]
            kwargs = {"low": low, "low_open": True} if low is not None else {"low": 0.0}
            return per_world(name, overrides.get(name, default), world_count, trailing, unit=unit, **kwargs)

        youngs = pw("youngs_modulus", config.youngs_modulus)
        density = pw("density", config.density)
        damping = pw("damping_constant", config.damping_constant)
        k_t = pw("tendon_stiffness", config.tendon_stiffness)
        pretension = pw("tendon_pretension", config.tendon_pretension)
        slack = pw("tendon_slack", np.asarray(config.tendon_slack), (TENDON_COUNT,))

        # Stiffness scales with E at fixed Poisson ratio and section: S, B = E x (unit-E matrices).
        s_unit = np.asarray(config.shear_matrix) / config.youngs_modulus
        b_unit = np.asarray(config.bend_matrix) / config.youngs_modulus
        n = config.element_count
        rest_length = np.full(n, config.length / n)
        rest_voronoi = np.empty(n)
        rest_voronoi[0] = 0.5 * rest_length[0]
        rest_voronoi[1:] = 0.5 * (rest_length[:-1] + rest_length[1:])
        second = config.second_moment
        phi = np.radians(config.tendon_angles)
        rho = config.tendon_offset * np.stack([np.cos(phi), np.sin(phi), np.zeros(4)], axis=1)
        # cos/sin of 90, 180, 270 deg leave ~1e-18 m residues that break the +-d1 / +-d2 mirror symmetry
        # at float32 rounding level (tests/softsim/test_arm_contracts.py, mirrored tips); drop them.
        rho[np.abs(rho) < 1e-12 * config.tendon_offset] = 0.0

        def arr(values, dtype):
            return wp.array(np.asarray(values, dtype=np.float32), dtype=dtype, device=device)

        p = RodParams()
        p.rest_length = arr(rest_length, float)
        p.rest_voronoi = arr(rest_voronoi, float)
        p.rest_curvature = arr(np.zeros((n, 3)), wp.vec3)
        p.shear_matrix = arr(youngs[:, None] * s_unit, wp.vec3)
        p.bend_matrix = arr(youngs[:, None] * b_unit, wp.vec3)
        p.linear_density = arr(density * config.area, float)
        p.inertia_density = arr(density[:, None] * np.array([[second, second, 2.0 * second]]), wp.vec3)
        p.translational_damping = arr(damping, float)
        p.rotational_damping = arr(damping, float)
        p.gravity = arr(np.asarray(config.gravity)[None], wp.vec3)
        p.base_position = wp.array(np.asarray(config.base_position, np.float64)[None], dtype=wp.vec3d, device=device)
        p.base_orientation = wp.array(
            np.asarray(config.base_quaternion, np.float64)[None], dtype=wp.quatd, device=device
        )
        p.tendon_offset = arr(rho, wp.vec3)
        p.tendon_stiffness = arr(k_t, float)
        p.tendon_pretension = arr(pretension, float)
        p.tendon_slack = wp.array(slack.astype(np.float32), dtype=float, device=device)
        # Path length of each tendon on the straight rod at equilibrium under its own pretension: the four
        # tendons compress the rod by sum T_pre / EA, per world (each world's E and pretension; one value
        # when both are shared). EA = S_3 E / E_config, which is S_3 itself at the config's E.
        axial = config.shear_matrix[2] * (youngs / config.youngs_modulus)
        rest_path = float(rest_length.sum()) * (1.0 - TENDON_COUNT * pretension / axial)
        # The same less the rod's rest length as the kernels add it up (their float32 l0_j, here in
        # float64): the kernels sum the path's deviation from that length, whose float32 quantum is ~1e-10 m
        # where the whole 0.3 m path's is 3e-8 m.
        p.rest_path_offset = arr(rest_path - float(rest_length.astype(np.float32).astype(np.float64).sum()), float)
        p.capstan_radius = config.capstan_radius
        p.capstan_rate_limit = config.capstan_rate_limit
        p.capstan_accel_limit = config.capstan_accel_limit
        p.capstan_gain = config.capstan_gain
        p.element_count = n
        values = {
            "youngs_modulus": youngs,
            "density": density,
            "damping_constant": damping,
            "tendon_stiffness": k_t,
            "tendon_pretension": pretension,
            "tendon_slack": slack,
        }
        model = cls(config, world_count, device, p, values)
        model.rest_path_length = rest_path
        """Tendon path length [m] of the straight rod at equilibrium, shape (1,) or (world_count,): one per
        world whose E or pretension is its own."""
        return model

    # ---- allocation -------------------------------------------------------------------------------
    def straight_configuration(self) -> tuple[np.ndarray, np.ndarray]:
        """Node positions (P, node_count, 3) and element quaternions (element_count, 4) of the rest shape: the
        straight rod compressed by the tendons' pretension (4 T_pre / EA), so that it is an equilibrium. One
        shape per entry of :attr:`rest_path_length` (P = 1 or world_count): each world's own E and
        pretension set its compression."""
        c = self.config
        q = np.asarray(c.base_quaternion, dtype=np.float64)
        d3 = _rotate(q, np.array([0.0, 0.0, 1.0]))
        s = np.stack([np.linspace(0.0, length, self.node_count) for length in self.rest_path_length])
        x = np.asarray(c.base_position)[None, None] + s[..., None] * d3[None, None]
        return x, np.tile(q, (self.element_count, 1))

    def state(self, requires_grad: bool = False) -> State:
        """A state at rest in the straight configuration, capstans at 0."""
        wp = warp()
        x, q = self.straight_configuration()
        w, n = self.world_count, self.element_count
        x = x[np.arange(w) % x.shape[0]]

        def full(a, dtype):
            data = np.broadcast_to(a, (w, *a.shape[-2:])).astype(
                np.float64 if dtype in (wp.vec3d, wp.quatd) else np.float32
            )
            return wp.array(data, dtype=dtype, device=self.device, requires_grad=requires_grad)

        def zeros(shape, dtype):
            return wp.zeros(shape, dtype=dtype, device=self.device, requires_grad=requires_grad)

        tension = np.full((w, TENDON_COUNT), 0.0)
        tension[:] = self.per_world["tendon_pretension"][np.arange(w) % self.per_world["tendon_pretension"].shape[0]][
            :, None
        ]
        return State(
            node_position=full(x, wp.vec3d),
            node_velocity=zeros((w, n + 1), wp.vec3),
            element_orientation=full(q, wp.quatd),
            element_angular_velocity=zeros((w, n), wp.vec3),
            capstan_angle=zeros((w, TENDON_COUNT), float),
            capstan_rate=zeros((w, TENDON_COUNT), float),
            tendon_tension=wp.array(
                tension.astype(np.float32), dtype=float, device=self.device, requires_grad=requires_grad
            ),
        )

    def control(self, requires_grad: bool = False) -> Control:
        """Zero commands and loads."""
        wp = warp()
        w = self.world_count
        return Control(
            capstan_angle_command=wp.zeros(
                (w, TENDON_COUNT), dtype=float, device=self.device, requires_grad=requires_grad
            ),
            tip_force=wp.zeros(w, dtype=wp.vec3, device=self.device),
            tip_couple=wp.zeros(w, dtype=wp.vec3, device=self.device),
        )

    def set_commands(self, control: Control, commands) -> None:
        """Check and upload capstan angle commands, shape (world_count, 4) [rad].

        ``commands`` may be a torch tensor on the model's device: it is checked and copied there (on CUDA
        no command passes through the host).

        Raises:
            ValueError: wrong shape, a NaN, or an angle beyond +-capstan_angle_limit (never clamped).
        """
        from softsim.arm.observe import act_spec

        a = act_spec(self.config).check(commands, "capstan_angle_command")
        if is_tensor(a):
            write(control.capstan_angle_command, a, "capstan_angle_command")
            return
        a = np.broadcast_to(a, (self.world_count, TENDON_COUNT)) if a.ndim == 1 else a
        if a.shape != (self.world_count, TENDON_COUNT):
            raise ValueError(f"capstan_angle_command must have shape ({self.world_count}, 4), got {a.shape}")
        control.capstan_angle_command.assign(a.astype(np.float32))


def _rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate v by the unit quaternion q = (x, y, z, w)."""
    u, s = q[:3], q[3]
    return 2.0 * np.dot(u, v) * u + (s * s - np.dot(u, u)) * v + 2.0 * s * np.cross(u, v)


def quaternion_about(axis, angle: float) -> tuple[float, float, float, float]:
    """Unit quaternion (x, y, z, w) of a rotation by ``angle`` [rad] about ``axis``."""
    a = np.asarray(axis, dtype=np.float64)
    a = a / np.linalg.norm(a)
    s = math.sin(0.5 * angle)
    return (float(a[0] * s), float(a[1] * s), float(a[2] * s), float(math.cos(0.5 * angle)))
