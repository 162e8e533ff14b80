"""Model, State and Control of the cyborg cockroach (DESIGN.md "Model / State / Control / Solver")."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from softsim.cockroach.config import (
    AVERAGED_STEP_FRACTION,
    LLS_STEP_PHASE,
    PER_WORLD_PARAMETERS,
    RANDOM_EFFECTS,
    VALID_AMPLITUDE_UA,
    CockroachConfig,
    Stimulus,
)
from softsim.device import resolve_device, warp
from softsim.params import per_world
from softsim.tensors import is_tensor, write

MECHANICAL_PARAMETERS = ("mass", "inertia", "leg_length", "leg_stiffness", "cop_offset", "touchdown_angle")
"""Per-world parameters of the LLS mechanics; shared by every world unless overridden."""

BEHAVIOUR_FIELDS = (
    "gain",
    "walking",
    "heading_noise",
    "train_steps_left",
    "response_kind",
    "response_sign",
    "response_scale",
    "response_amplitude",
    "response_latency",
    "response_elapsed",
    "rng",
)
"""State fields of the stimulus-response and wandering layer, common to both templates."""

LEGGED_FIELDS = (
    "body_position",
    "body_heading",
    "body_velocity",
    "yaw_rate",
    "thrust_integral",
    "foot_position",
    "stance_side",
    "leg_loaded",
    "step_count",
    "speed_reference",
    "heading_reference",
) + BEHAVIOUR_FIELDS
"""State fields of the legged template, in kernel order."""

AVERAGED_FIELDS = ("body_position", "body_heading", "body_speed") + BEHAVIOUR_FIELDS
"""State fields of the averaged template, in kernel order."""


def _dtypes(template: str) -> dict:
    wp = warp()
    common = {
        "gain": wp.float32,
        "walking": wp.int32,
        "heading_noise": wp.float32,
        "train_steps_left": wp.int32,
        "response_kind": wp.int32,
        "response_sign": wp.float32,
        "response_scale": wp.float32,
        "response_amplitude": wp.float32,
        "response_latency": wp.float32,
        "response_elapsed": wp.float32,
        "rng": wp.uint32,
    }
    if template == "averaged":
        return {"body_position": wp.vec2, "body_heading": wp.float32, "body_speed": wp.float32, **common}
    return {
        "body_position": wp.vec2d,
        "body_heading": wp.float64,
        "body_velocity": wp.vec2d,
        "yaw_rate": wp.float64,
        "thrust_integral": wp.float64,
        "foot_position": wp.vec2d,
        "stance_side": wp.int32,
        "leg_loaded": wp.int32,
        "step_count": wp.int32,
        "speed_reference": wp.float64,
        "heading_reference": wp.float64,
        **common,
    }


@dataclass
class State:
    """Cockroach state at one instant; every array has shape (world_count,).

    The legged template keeps its mechanics in float64 (energy conservation to 1e-6 per stride and
    event location need it; models.md 3.4), the averaged template in float32. Fields a template does not
    use are ``None``.
    """

    body_position: object = None
    """Centre-of-mass position (x, y) [m], shape (world_count,), vec2d (legged) or vec2 (averaged)."""
    body_heading: object = None
    """Body-axis heading theta [rad], counter-clockwise from +x, unwrapped, shape (world_count,),
    float64 (legged) or float32 (averaged)."""
    body_velocity: object = None
    """Centre-of-mass velocity [m/s], shape (world_count,), vec2d. Legged only."""
    yaw_rate: object = None
    """Yaw rate d theta / dt [rad/s], shape (world_count,), float64. Legged only."""
    thrust_integral: object = None
    """Integral term z of the forward-speed loop [m/s^2], shape (world_count,), float64. Legged only."""
    foot_position: object = None
    """Stance foot position f [m], shape (world_count,), vec2d. Legged only."""
    stance_side: object = None
    """Stance tripod: +1 left, -1 right, shape (world_count,), int32. Legged only."""
    leg_loaded: object = None
    """1 once the stance leg has been compressed past the load threshold, shape (world_count,), int32.
    Legged only."""
    step_count: object = None
    """Touchdowns since reset (two per stride), shape (world_count,), int32. Legged only."""
    speed_reference: object = None
    """Reference (averaged-template) speed the legged body tracks [m/s], shape (world_count,), float64.
    Legged only."""
    heading_reference: object = None
    """Reference heading the legged body tracks [rad], shape (world_count,), float64. Legged only."""
    body_speed: object = None
    """Forward speed v [m/s], shape (world_count,), float32. Averaged only."""
    gain: object = None
    """Habituation gain g in [g_min, 1] [1], shape (world_count,), float32."""
    walking: object = None
    """1 while walking, 0 while stopped (walk/stop bouts), shape (world_count,), int32."""
    heading_noise: object = None
    """OU heading-rate noise omega_n [rad/s], shape (world_count,), float32."""
    train_steps_left: object = None
    """Solver steps left in the running stimulus train (0: none runs), shape (world_count,), int32."""
    response_kind: object = None
    """Response in progress: 0 none, 1 turn, 2 run, shape (world_count,), int32."""
    response_sign: object = None
    """Turn direction of the response: +1 counter-clockwise (left), -1 clockwise, shape (world_count,),
    float32."""
    response_scale: object = None
    """Gain g at the onset of the response [1], shape (world_count,), float32."""
    response_amplitude: object = None
    """Current of the stimulus that started the response [uA], shape (world_count,), float32."""
    response_latency: object = None
    """Latency of the response after its train onset [s], shape (world_count,), float32."""
    response_elapsed: object = None
    """Time since the onset of the response's train [s], shape (world_count,), float32."""
    rng: object = None
    """Warp random-number state of each world, shape (world_count,), uint32."""

    def field_names(self) -> tuple[str, ...]:
        """Names of the arrays this state holds, in kernel order."""
        return LEGGED_FIELDS if self.foot_position is not None else AVERAGED_FIELDS

    def kernel_args(self) -> list:
        """Kernel arguments, in kernel order: the template's arrays, then the behavioural ones gathered in
        one ``kernels.BehaviourArrays``."""
        from softsim.cockroach import kernels

        behaviour = kernels.BehaviourArrays()
        for name in BEHAVIOUR_FIELDS:
            setattr(behaviour, name, getattr(self, name))
        return [getattr(self, name) for name in self.field_names() if name not in BEHAVIOUR_FIELDS] + [behaviour]

    def assign(self, other: State) -> None:
        """Copy ``other`` into this state's arrays."""
        wp = warp()
        for name in self.field_names():
            wp.copy(getattr(self, name), getattr(other, name))

    def numpy(self) -> dict[str, np.ndarray]:
        """Host copies of every array (copies even on the CPU, where Warp shares host memory)."""
        return {name: np.array(getattr(self, name).numpy(), copy=True) for name in self.field_names()}


@dataclass
class Control:
    """Stimulation input of one step; every array has shape (world_count,)."""

    stimulus: object
    """Stimulus code (:class:`Stimulus`: 0 none, 1 left antenna, 2 right antenna, 3 cerci),
    shape (world_count,), int32."""
    amplitude: object
    """Stimulus current [uA], shape (world_count,), float32; ignored where the code is 0."""

    def set(self, stimulus, amplitude) -> None:
        """Write the stimulation of every world, after checking it.

        Args:
            stimulus: codes, a scalar or shape (world_count,); integers 0..3 (see :class:`Stimulus`).
            amplitude: currents [uA], a scalar or shape (world_count,); where a stimulus is given it must
                lie in :data:`~softsim.cockroach.config.VALID_AMPLITUDE_UA` (40-160 uA), where the
                response model is valid.

        Raises:
            ValueError: on a non-integer or unknown code, a wrong shape, or a current outside the range.
        """
        if is_tensor(stimulus):
            self._set_tensors(stimulus, amplitude)
            return
        n = self.stimulus.shape[0]
        codes, amps = np.asarray(stimulus, dtype=np.float64), np.asarray(amplitude, dtype=np.float64)
        for name, a in (("stimulus", codes), ("amplitude", amps)):
            if a.shape not in ((), (n,)):
                raise ValueError(f"{name} must be a scalar or have shape ({n},), got {a.shape}")
        codes, amps = np.broadcast_to(codes, (n,)), np.broadcast_to(amps, (n,))
        valid_codes = np.isin(codes, [int(s) for s in Stimulus])
        if not valid_codes.all():
            i = int(np.argmin(valid_codes))
            raise ValueError(
                f"stimulus[{i}] = {float(codes[i])!r} is not a stimulus code; use 0 (none), 1 (left antenna), "
                f"2 (right antenna) or 3 (cerci)"
            )
        active = codes != 0
        lo, hi = VALID_AMPLITUDE_UA
        bad = active & ~((amps >= lo) & (amps <= hi))  # NaN fails both comparisons
        if bad.any():
            i = int(np.argmax(bad))
            raise ValueError(
                f"amplitude[{i}] = {float(amps[i])!r} uA is outside the range [{lo}, {hi}] uA on which the "
                f"stimulus-response model is valid (calibrated on 50-150 uA)"
            )
        amps = np.where(active, amps, 0.0)
        self.stimulus.assign(codes.astype(np.int32))
        self.amplitude.assign(amps.astype(np.float32))

    def _set_tensors(self, stimulus, amplitude) -> None:
        """:meth:`set` from torch tensors of shape (world_count,) on the device: checked and written there
        (on CUDA only the checks' verdicts are read back)."""
        import torch

        codes, amps = stimulus.to(torch.float64), amplitude.to(torch.float64)
        valid_codes = torch.isin(codes, torch.arange(len(Stimulus), dtype=torch.float64, device=codes.device))
        if not bool(valid_codes.all()):
            i = int(torch.nonzero(~valid_codes)[0])
            raise ValueError(
                f"stimulus[{i}] = {float(codes[i])!r} is not a stimulus code; use 0 (none), 1 (left antenna), "
                f"2 (right antenna) or 3 (cerci)"
            )
        active = codes != 0
        lo, hi = VALID_AMPLITUDE_UA
        bad = active & ~((amps >= lo) & (amps <= hi))
        if bool(bad.any()):
            i = int(torch.nonzero(bad)[0])
            raise ValueError(
                f"amplitude[{i}] = {float(amps[i])!r} uA is outside the range [{lo}, {hi}] uA on which the "
                f"stimulus-response model is valid (calibrated on 50-150 uA)"
            )
        write(self.stimulus, codes.to(torch.int32), "stimulus")
        write(self.amplitude, torch.where(active, amps, 0.0), "amplitude")


def sample_random_effects(config: CockroachConfig, world_count: int, seed: int) -> dict[str, np.ndarray]:
    """Draw the per-animal random effects of models.md 3.3, one value per world.

    The draws come from ``np.random.default_rng(seed)`` in the order of
    :data:`~softsim.cockroach.config.RANDOM_EFFECTS`, each as one vector of ``world_count`` values:
    responder ~ Bernoulli(responder_fraction) [E15]; a responder's response probability p_0 ~ Beta with
    the configured mean and concentration; turn and run gains ~ LogN(0, gain_log_std); habituation rate
    = alpha_h LogN(0, 0.3); recovery time = tau_rec LogN(0, 0.5); own speed v_0 ~ U(base_speed_range);
    the world's random-stream seed ~ U{0, ..., 2^31 - 2}.

    Returns:
        name -> array of shape (world_count,).
    """
    rng = np.random.default_rng(seed)
    c = config
    a = c.responder_probability_mean * c.responder_probability_concentration
    b = (1.0 - c.responder_probability_mean) * c.responder_probability_concentration
    n = world_count
    draws = {
        "responder": (rng.random(n) < c.responder_fraction).astype(np.float64),
        "response_probability": rng.beta(a, b, n),
        "turn_gain": np.exp(c.gain_log_std * rng.standard_normal(n)),
        "run_gain": np.exp(c.gain_log_std * rng.standard_normal(n)),
        "habituation_rate": np.minimum(  # a factor above 1 / alpha_h would make alpha_h > 1
            c.habituation_rate * np.exp(c.habituation_rate_log_std * rng.standard_normal(n)), 1.0
        ),
        "recovery_time": c.recovery_time * np.exp(c.recovery_time_log_std * rng.standard_normal(n)),
        "base_speed": rng.uniform(c.base_speed_range[0], c.base_speed_range[1], n),
        "rng_seed": rng.integers(0, 2**31 - 1, n).astype(np.float64),
    }
    assert tuple(draws) == RANDOM_EFFECTS
    return draws


class Model:
    """Static parameters of a batch of ``world_count`` cockroaches on one device.

    Build with :meth:`from_config`. The LLS mechanics are shared unless overridden; the per-animal random
    effects are drawn per world from ``seed`` (see :func:`sample_random_effects`) unless overridden. World
    ``i`` of a batch equals a single-world model built with world ``i``'s values of
    :meth:`per_world_parameters` (``rng_seed`` included).
    """

    def __init__(self, config: CockroachConfig, world_count: int, device: str, seed: int, values: dict, params):
        self.config = config
        """The configuration the model was built from."""
        self.world_count = world_count
        """Number of worlds (animals) simulated together."""
        self.device = device
        """Warp device name."""
        self.seed = seed
        """Seed of the random effects."""
        self.template = config.template
        """``"legged"`` or ``"averaged"``."""
        self.values = values
        """Per-world parameters as given to the kernels: name -> array of shape (1,) or (world_count,)."""
        self.params = params
        """Kernel parameter struct (:class:`softsim.cockroach.kernels.CockroachParams`)."""
        self.dt_max = _dt_bound(config, values)
        """Largest accepted solver step [s] (models.md 3.5; see :meth:`check_dt`)."""

    @classmethod
    def from_config(
        cls,
        config: CockroachConfig | None = None,
        *,
        world_count: int = 1,
        device: str | None = None,
        seed: int = 0,
        **per_world_overrides,
    ) -> Model:
        """Allocate the model on a device.

        Args:
            config: the animal and its templates; ``CockroachConfig()`` by default.
            world_count: number of animals simulated together.
            device: Warp device (see :func:`softsim.device.resolve_device`).
            seed: seed of the per-animal random effects (an integer >= 0).
            **per_world_overrides: values of the parameters in
                :data:`~softsim.cockroach.config.PER_WORLD_PARAMETERS`, each a scalar or an array of shape
                (world_count,); they replace the config value or the random draw.

        Raises:
            ValueError: unknown override, wrong shape, a value outside its range, or a bad seed.
        """
        config = config if config is not None else CockroachConfig()
        if not isinstance(config, CockroachConfig):
            raise ValueError(f"config must be a CockroachConfig, got {type(config).__name__}")
        if isinstance(world_count, bool) or not isinstance(world_count, int | np.integer) or world_count < 1:
            raise ValueError(f"world_count = {world_count!r} must be an integer >= 1")
        if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
            raise ValueError(f"seed = {seed!r} must be an integer >= 0")
        world_count, seed = int(world_count), int(seed)
        unknown = set(per_world_overrides) - set(PER_WORLD_PARAMETERS)
        if unknown:
            raise ValueError(f"unknown per-world parameter(s) {sorted(unknown)}; known: {sorted(PER_WORLD_PARAMETERS)}")
        device = resolve_device(device)
        draws = sample_random_effects(config, world_count, seed)
        values = {}
        for name, (unit, low, high, low_open) in PER_WORLD_PARAMETERS.items():
            default = getattr(config, name) if name in MECHANICAL_PARAMETERS else draws[name]
            raw = per_world_overrides.get(name, default)
            if np.ndim(raw) == 1 and np.shape(raw)[0] != world_count:
                raise ValueError(f"{name} must be a scalar or have shape ({world_count},), got {np.shape(raw)}")
            v = per_world(name, raw, world_count, unit=unit, low=low, high=high, low_open=low_open)
            if name in ("responder", "rng_seed") and not (v == np.round(v)).all():
                i = int(np.argmax(v != np.round(v)))
                raise ValueError(f"{name}[{i}] = {v[i]!r} must be an integer")
            values[name] = v
        return cls(config, world_count, device, seed, values, _build_params(config, values, device))

    # ---- parameters -------------------------------------------------------------------------------
    def per_world_parameters(self) -> dict[str, np.ndarray]:
        """Every per-world parameter expanded to shape (world_count,) (float64 host copies)."""
        return {k: np.broadcast_to(v, (self.world_count,)).astype(np.float64) for k, v in self.values.items()}

    def check_dt(self, dt) -> float:
        """Return ``dt`` as a float if the solver accepts it.

        The legged template keeps omega dt <= 0.023 for its fastest rate (models.md 3.5: dt <= 1 ms at
        sqrt(k/m) = 23 rad/s); both templates resolve their shortest behavioural time scale with 10 steps
        (:data:`~softsim.cockroach.config.AVERAGED_STEP_FRACTION`). The stimulus train must be a whole
        number of steps.

        Raises:
            ValueError: if ``dt`` is not positive, above :attr:`dt_max` (the message gives the bound), or
                does not divide the train duration.
        """
        try:
            dt = float(dt)
        except (TypeError, ValueError):
            raise ValueError(f"dt must be a number [s], got {dt!r}") from None
        if not (math.isfinite(dt) and dt > 0.0):
            raise ValueError(f"dt = {dt!r} s must be positive and finite")
        if dt > self.dt_max * (1.0 + 1e-12):
            raise ValueError(
                f"dt = {dt} s is above the stable step bound {self.dt_max:.6g} s of the {self.template} "
                "template (models.md 3.5)"
            )
        self.train_steps(dt)
        return dt

    def train_steps(self, dt: float) -> int:
        """Number of solver steps of ``dt`` in one stimulus train.

        Raises:
            ValueError: if the train is not a whole number of steps.
        """
        steps = self.config.train_duration / dt
        if abs(steps - round(steps)) > 1e-6 * steps or round(steps) < 1:
            raise ValueError(f"dt = {dt} s must divide the stimulus train duration {self.config.train_duration} s")
        return int(round(steps))

    # ---- allocation -------------------------------------------------------------------------------
    def state(self) -> State:
        """A state at the initial condition (see :meth:`reset`)."""
        wp = warp()
        names = LEGGED_FIELDS if self.template == "legged" else AVERAGED_FIELDS
        dtypes = _dtypes(self.template)
        state = State(**{n: wp.zeros(self.world_count, dtype=dtypes[n], device=self.device) for n in names})
        self.reset(state)
        return state

    def reset(self, state: State) -> None:
        """Write the initial condition into ``state``: body at the origin with heading 0 and the
        configured initial speed, the initial stance foot touching down (legged), a rested animal
        (g = 1) that walks, heading noise drawn from its stationary law, fresh random streams."""
        from softsim.cockroach import kernels

        wp = warp()
        kernel = kernels.reset_legged_kernel if self.template == "legged" else kernels.reset_averaged_kernel
        wp.launch(kernel, dim=self.world_count, inputs=[self.params], outputs=state.kernel_args(), device=self.device)

    def control(self) -> Control:
        """No stimulation in every world."""
        wp = warp()
        return Control(
            stimulus=wp.zeros(self.world_count, dtype=wp.int32, device=self.device),
            amplitude=wp.zeros(self.world_count, dtype=wp.float32, device=self.device),
        )


def _dt_bound(config: CockroachConfig, values: dict) -> float:
    behaviour = AVERAGED_STEP_FRACTION * min(config.speed_time_constant, config.heading_noise_time, config.kernel_edge)
    if config.template == "averaged":
        return behaviour
    m, inertia = values["mass"], values["inertia"]
    k, d = values["leg_stiffness"], values["cop_offset"]
    rates = [float(np.max(np.sqrt(k / m))), float(np.max(np.sqrt(k * d * d / inertia)))]
    if config.regulation:
        rates += [
            config.heading_bandwidth,
            1.0 / config.speed_loop_time_constant,
            1.0 / math.sqrt(config.speed_loop_time_constant * config.speed_loop_integral_time),
            1.0 / config.lateral_time_constant,
        ]
    return min(behaviour, LLS_STEP_PHASE / max(rates))


def _build_params(config: CockroachConfig, values: dict, device: str):
    from softsim.cockroach import kernels

    wp = warp()

    def arr(x, dtype):
        return wp.array(np.ascontiguousarray(x), dtype=dtype, device=device)

    p = kernels.CockroachParams()
    for name in MECHANICAL_PARAMETERS:
        setattr(p, name, arr(values[name].astype(np.float64), wp.float64))
    responder, p0 = np.broadcast_arrays(values["responder"], values["response_probability"])
    effective = np.where(responder > 0.5, p0, config.nonresponder_probability)
    p.response_probability = arr(effective.astype(np.float32), wp.float32)
    for name in ("base_speed", "turn_gain", "run_gain", "habituation_rate", "recovery_time"):
        setattr(p, name, arr(values[name].astype(np.float32), wp.float32))
    p.rng_seed = arr(values["rng_seed"].astype(np.int32), wp.int32)
    p.regulation = int(config.regulation)
    for name in (
        "speed_loop_time_constant",
        "speed_loop_integral_time",
        "lateral_time_constant",
        "heading_bandwidth",
        "heading_damping_ratio",
        "leg_load_threshold",
        "leg_stretch_threshold",
        "initial_speed",
        "initial_slip_angle",
        "initial_yaw_rate",
    ):
        setattr(p, name, wp.float64(getattr(config, name)))
    p.initial_side = 1 if config.initial_stance == "left" else -1
    c = kernels.ResponseConstants()
    c.calibration_current_low, c.calibration_current_high = config.calibration_current
    c.turn_angle_low, c.turn_angle_high = config.turn_angle
    c.turn_rate_low, c.turn_rate_high = config.turn_rate
    c.run_speed_low, c.run_speed_high = config.run_speed
    c.run_distance_low, c.run_distance_high = config.run_distance
    for name in (
        "kernel_edge",
        "latency_mean",
        "latency_std",
        "wrong_direction_probability",
        "minimum_gain",
        "walk_bout_mean",
        "stop_bout_mean",
        "heading_noise_std",
        "heading_noise_time",
        "speed_time_constant",
    ):
        setattr(c, name, float(getattr(config, name)))
    c.walk_stop_bouts = int(config.walk_stop_bouts)
    p.response = c
    return p
