"""A Neural ODE dynamics model, dx/dt = f_theta(x, u), rolled out over a control horizon.

The input u is held constant over each control period dt (zero-order hold, as a plant sees it), and
the state after one period is found by a fixed-step RK4 written here (classic 1/6, 1/3, 1/3, 1/6
weights, ``substeps`` steps per period; batched over the leading axis) or by a torchdiffeq solver chosen
by name. The MLP works on normalised quantities: inputs ``(x - x_mean) / x_std`` and
``(u - u_mean) / u_std``, output scaled back as ``dxdt_mean + dxdt_std * mlp(...)``; the six statistics
are buffers, so they travel with the state dict and the checkpoint.

Implements :class:`control.dynamics.DynamicsModel` on any device the module is moved to.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import torch
from torch import nn

CHECKPOINT_FORMAT = "softsim.neural_ode"
CHECKPOINT_VERSION = 1
_TORCHDIFFEQ_FIXED = ("euler", "midpoint", "heun2", "heun3", "rk4", "explicit_adams", "implicit_adams")


def _software_version() -> str:
    import softsim

    return softsim.__version__


def _same_release(a: str, b: str) -> bool:
    """Checkpoints are compatible within one major.minor release (patch releases keep the format)."""
    return a.split(".")[:2] == b.split(".")[:2]


@dataclass(frozen=True)
class FoldedMLP:
    """A Neural ODE's vector field in folded form (:meth:`NeuralODE.folded_parameters`); row-vector layout."""

    w_state: torch.Tensor
    """First layer's state weights, normalisation folded in, shape (n, h1)."""
    w_action: torch.Tensor
    """First layer's input weights, normalisation folded in, shape (m, h1)."""
    b_first: torch.Tensor
    """First layer's bias with both input means folded in, shape (h1,)."""
    hidden: tuple[tuple[torch.Tensor, torch.Tensor], ...]
    """``(W, b)`` of each hidden-to-hidden layer, shapes (h_i, h_i+1) and (h_i+1,)."""
    w_out: torch.Tensor
    """Output weights scaled by ``dxdt_std``, shape (h_last, n)."""
    b_out: torch.Tensor
    """Output bias, ``dxdt`` de-normalisation folded in, shape (n,)."""


class NeuralODE(nn.Module):
    """dx/dt = f_theta(x, u) with an MLP f_theta on normalised inputs.

    Args:
        state_dim: n, length of the state.
        action_dim: m, length of the input.
        dt: control period [s] between two predicted states.
        hidden: widths of the hidden layers; (128, 128, 128) follows the MLP of the peer baselines
            (research/peers-control.md, "How it was measured").
        solver: ``"rk4"`` for the built-in fixed-step RK4, or the name of a torchdiffeq method (e.g.
            ``"euler"``, ``"dopri5"``; torchdiffeq's own ``"rk4"`` is its 3/8 rule and is not reachable
            by this name).
        substeps: fixed steps per control period (fixed-step solvers).
        rtol: relative tolerance of adaptive torchdiffeq solvers.
        atol: absolute tolerance of adaptive torchdiffeq solvers.
        invariant: state components the vector field does not read (its value is the same wherever they
            are), e.g. a swimming robot's position in open water: dx/dt may depend on its heading and speed
            but not on where it is. The MLP sees them as their mean. Empty by default.

    Attributes:
        robot, state_names, action_names, extra: checkpoint metadata (set by :meth:`load`, else empty).
    """

    def __init__(
        self,
        state_dim: int,
        action_dim: int,
        *,
        dt: float,
        hidden=(128, 128, 128),
        solver: str = "rk4",
        substeps: int = 1,
        rtol: float = 1e-6,
        atol: float = 1e-8,
        invariant=(),
    ):
        super().__init__()
        for name, v in (("state_dim", state_dim), ("action_dim", action_dim), ("substeps", substeps)):
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {v!r}")
        hidden = tuple(hidden)
        if not all(isinstance(h, int) and not isinstance(h, bool) and h >= 1 for h in hidden):
            raise ValueError(f"hidden must be a sequence of integers >= 1, got {hidden!r}")
        dt = float(dt)
        if not (dt > 0 and dt < float("inf")):
            raise ValueError(f"dt = {dt!r} s is outside the allowed range (0, inf) s")
        for name, v in (("rtol", rtol), ("atol", atol)):
            if not (float(v) > 0 and float(v) < float("inf")):
                raise ValueError(f"{name} = {v!r} is outside the allowed range (0, inf)")
        if solver != "rk4":
            _torchdiffeq_solvers(solver)
        self.state_dim, self.action_dim, self.dt = state_dim, action_dim, dt
        self.hidden, self.solver, self.substeps = hidden, solver, substeps
        self.rtol, self.atol = float(rtol), float(atol)
        invariant = tuple(sorted(set(invariant)))
        if any(isinstance(i, bool) or not isinstance(i, int) or not 0 <= i < state_dim for i in invariant):
            raise ValueError(f"invariant must name state components in [0, {state_dim}), got {invariant!r}")
        self.invariant = invariant
        widths = (state_dim + action_dim, *hidden, state_dim)
        layers: list[nn.Module] = []
        for i in range(len(widths) - 1):
            layers.append(nn.Linear(widths[i], widths[i + 1]))
            if i < len(widths) - 2:
                layers.append(nn.Tanh())  # smooth, so the vector field and RK4's error expansion are too
        self.mlp = nn.Sequential(*layers)
        for name, dim in (("x", state_dim), ("u", action_dim), ("dxdt", state_dim)):
            self.register_buffer(f"{name}_mean", torch.zeros(dim))
            self.register_buffer(f"{name}_std", torch.ones(dim))
        read = torch.ones(state_dim)
        read[list(invariant)] = 0.0
        self.register_buffer("x_read", read, persistent=False)  # 0 on the invariant components
        self.robot: str | None = None
        self.state_names: tuple[str, ...] = ()
        self.action_names: tuple[str, ...] = ()
        self.extra: dict = {}

    # ------------------------------------------------------------------ normalisation

    def set_normalization(self, *, x_mean, x_std, u_mean, u_std, dxdt_mean, dxdt_std) -> None:
        """Set the normalisation statistics (usually computed from training data).

        Raises:
            ValueError: on a wrong length, a non-finite value or a std that is not > 0.
        """
        values = {
            "x_mean": x_mean,
            "x_std": x_std,
            "u_mean": u_mean,
            "u_std": u_std,
            "dxdt_mean": dxdt_mean,
            "dxdt_std": dxdt_std,
        }
        for name, value in values.items():
            buf = getattr(self, name)
            t = torch.as_tensor(value, dtype=buf.dtype).reshape(-1)
            if t.shape != buf.shape:
                raise ValueError(f"{name} must have {buf.shape[0]} entries, got {tuple(t.shape)}")
            if not torch.isfinite(t).all() or (name.endswith("_std") and (t <= 0).any()):
                raise ValueError(f"{name} must be finite" + (" and > 0" if name.endswith("_std") else ""))
            buf.copy_(t.to(buf.device))

    # ------------------------------------------------------------------ dynamics

    def vector_field(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """dx/dt at states ``x (..., n)`` under inputs ``u (..., m)``."""
        z = torch.cat(((x - self.x_mean) / self.x_std * self.x_read, (u - self.u_mean) / self.u_std), dim=-1)
        return self.dxdt_mean + self.dxdt_std * self.mlp(z)

    def _as_input(self, value, name: str, shape_tail: tuple[int, ...]) -> torch.Tensor:
        ref = self.x_mean  # inputs follow the module's device and dtype
        t = torch.as_tensor(value).to(device=ref.device, dtype=ref.dtype)
        if t.ndim != len(shape_tail) + 1 or tuple(t.shape[1:]) != shape_tail:
            raise ValueError(f"{name} must have shape (K, {', '.join(map(str, shape_tail))}), got {tuple(t.shape)}")
        return t

    def step(self, x, u) -> torch.Tensor:
        """State after one control period: ``x (K, n)``, ``u (K, m)`` -> ``(K, n)``."""
        x = self._as_input(x, "x", (self.state_dim,))
        u = self._as_input(u, "u", (self.action_dim,))
        if u.shape[0] != x.shape[0]:
            raise ValueError(f"x and u must have the same batch size K, got {x.shape[0]} and {u.shape[0]}")
        return self._step(x, u)

    def _step(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        if self.solver == "rk4":
            h = self.dt / self.substeps
            for _ in range(self.substeps):
                k1 = self.vector_field(x, u)
                k2 = self.vector_field(x + 0.5 * h * k1, u)
                k3 = self.vector_field(x + 0.5 * h * k2, u)
                k4 = self.vector_field(x + h * k3, u)
                x = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
            return x
        from torchdiffeq import odeint

        def field(_t, y):
            return self.vector_field(y, u)

        if self.solver in _TORCHDIFFEQ_FIXED:
            # the time grid itself is the step grid: substeps equal steps of dt / substeps
            grid = torch.linspace(0.0, self.dt, self.substeps + 1, dtype=x.dtype, device=x.device)
            return odeint(field, x, grid, method=self.solver)[-1]
        grid = torch.tensor([0.0, self.dt], dtype=x.dtype, device=x.device)
        return odeint(field, x, grid, method=self.solver, rtol=self.rtol, atol=self.atol)[-1]

    def rollout(self, x0, U, offset=None) -> torch.Tensor:
        """Predict ``X (K, H, n)`` from ``x0 (K, n)`` under ``U (K, H, m)``; ``X[:, k]`` follows ``U[:, k]``.

        Args:
            x0: ``(K, n)`` initial states.
            U: ``(K, H, m)`` inputs, each held over one control period.
            offset: optional ``(K, n)`` constant added to every predicted step,
                ``x_(k+1) = step(x_k, u_k) + d`` (the offset-free MPC augmentation of a model's bias).

        Raises:
            ValueError: on shapes other than these.
        """
        x, U, offset = self._rollout_inputs(x0, U, offset)
        if U.shape[1] == 0:
            return x.new_zeros((x.shape[0], 0, self.state_dim))
        if self._foldable() and not torch.is_grad_enabled():
            return self._rollout_folded(x, U, offset)
        states = []
        for k in range(U.shape[1]):
            x = self._step(x, U[:, k])
            if offset is not None:
                x = x + offset
            states.append(x)
        return torch.stack(states, dim=1)

    def _rollout_inputs(self, x0, U, offset=None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        """:meth:`rollout`'s arguments as tensors of the module's device and dtype, shapes checked."""
        x = self._as_input(x0, "x0", (self.state_dim,))
        U = torch.as_tensor(U)
        if U.ndim != 3:
            raise ValueError(f"U must have shape (K, H, {self.action_dim}), got {tuple(U.shape)}")
        U = self._as_input(U, "U", (U.shape[1], self.action_dim))
        if U.shape[0] != x.shape[0]:
            raise ValueError(f"x0 and U must have the same batch size K, got {x.shape[0]} and {U.shape[0]}")
        if offset is not None:
            offset = self._as_input(offset, "offset", (self.state_dim,))
            if offset.shape[0] != x.shape[0]:
                raise ValueError(
                    f"x0 and offset must have the same batch size K, got {x.shape[0]} and {offset.shape[0]}"
                )
        return x, U, offset

    def _foldable(self) -> bool:
        """The built-in RK4 on this class's own MLP vector field (a subclass may define another field)."""
        return self.solver == "rk4" and bool(self.hidden) and type(self).vector_field is NeuralODE.vector_field

    def folded_parameters(self) -> FoldedMLP:
        """The vector field's layers with the normalisation folded into the first and last ones.

        ``f(x, u) = tanh(... tanh(x Wx + u Wu + b1) W2 + b2 ...) W_out + b_out`` equals :meth:`vector_field`
        (up to float rounding): ``W1 [(x - mx) / sx, (u - mu) / su] + b1 = x Wx + (u Wu + b1')`` and the
        output's ``dxdt_mean + dxdt_std * (.)`` goes into the last layer. Used by the folded rollout and
        by :class:`control.tile_rollout.TileRollout`.

        Raises:
            ValueError: for a model without hidden layers.
        """
        if not self.hidden:
            raise ValueError("folded_parameters needs at least one hidden layer")
        n = self.state_dim
        linear = [layer for layer in self.mlp if isinstance(layer, nn.Linear)]
        first, last = linear[0], linear[-1]
        w_state = first.weight[:, :n] / self.x_std * self.x_read
        w_action = first.weight[:, n:] / self.u_std
        return FoldedMLP(
            w_state=w_state.T.contiguous(),
            w_action=w_action.T,  # a transposed view: the product the folded rollout has always taken
            b_first=first.bias - w_action @ self.u_mean - w_state @ self.x_mean,
            hidden=tuple((layer.weight.T, layer.bias) for layer in linear[1:-1]),
            w_out=(last.weight * self.dxdt_std[:, None]).T.contiguous(),
            b_out=last.bias * self.dxdt_std + self.dxdt_mean,
        )

    def _rollout_folded(self, x: torch.Tensor, U: torch.Tensor, offset: torch.Tensor | None = None) -> torch.Tensor:
        """RK4 rollout without autograd on :meth:`folded_parameters`.

        The same function as :meth:`_step` repeated (equal up to float rounding), in fewer operations: the
        input's part of the first layer ``u Wu + b1'`` is one matrix product for all H steps (u is held
        over each period, so the four RK4 stages share it); the hidden activations are computed in place.
        """
        folded = self.folded_parameters()
        wx, hidden, w_out, b_out = folded.w_state, folded.hidden, folded.w_out, folded.b_out
        n = self.state_dim
        K, H, m = U.shape
        # (H, K, h1): the input's part of the first layer, per step
        drive = torch.addmm(folded.b_first, U.transpose(0, 1).reshape(H * K, m), folded.w_action).reshape(H, K, -1)

        def field(z: torch.Tensor, c: torch.Tensor) -> torch.Tensor:
            a = torch.addmm(c, z, wx).tanh_()
            for w, b in hidden:
                a = torch.addmm(b, a, w).tanh_()
            return torch.addmm(b_out, a, w_out)

        h = self.dt / self.substeps
        X = torch.empty((K, H, n), dtype=x.dtype, device=x.device)
        for k in range(H):
            c = drive[k]
            for _ in range(self.substeps):
                k1 = field(x, c)
                k2 = field(torch.add(x, k1, alpha=0.5 * h), c)
                k3 = field(torch.add(x, k2, alpha=0.5 * h), c)
                k4 = field(torch.add(x, k3, alpha=h), c)
                k1.add_(k2, alpha=2.0).add_(k3, alpha=2.0).add_(k4)
                x = torch.add(x, k1, alpha=h / 6.0)
            if offset is not None:
                x.add_(offset)
            X[:, k] = x
        return X

    def forward(self, x0, U) -> torch.Tensor:
        """Same as :meth:`rollout`."""
        return self.rollout(x0, U)

    # ------------------------------------------------------------------ checkpoints

    def config(self) -> dict:
        """Constructor arguments, as stored in a checkpoint."""
        return {
            "state_dim": self.state_dim,
            "action_dim": self.action_dim,
            "dt": self.dt,
            "hidden": list(self.hidden),
            "solver": self.solver,
            "substeps": self.substeps,
            "rtol": self.rtol,
            "atol": self.atol,
            **({"invariant": list(self.invariant)} if self.invariant else {}),  # absent: none (older files too)
        }

    def save(self, path, *, robot: str, state_names, action_names, extra: dict | None = None) -> None:
        """Write a checkpoint: weights, normalisation, configuration and metadata.

        Args:
            path: file to write (parent directories are created).
            robot: robot the model was trained for, e.g. ``"arm"``.
            state_names: one name per state component.
            action_names: one name per input component.
            extra: JSON-like metadata (numbers, strings, lists, dicts), e.g. training report and
                conformal bounds.

        Raises:
            ValueError: if the name lists do not match the dimensions.
        """
        state_names, action_names = tuple(map(str, state_names)), tuple(map(str, action_names))
        if len(state_names) != self.state_dim or len(action_names) != self.action_dim:
            raise ValueError(
                f"state_names/action_names have {len(state_names)}/{len(action_names)} entries, "
                f"the model has state_dim {self.state_dim} and action_dim {self.action_dim}"
            )
        if not isinstance(robot, str) or not robot:
            raise ValueError(f"robot must be a non-empty string, got {robot!r}")
        payload = {
            "format": CHECKPOINT_FORMAT,
            "format_version": CHECKPOINT_VERSION,
            "software_version": _software_version(),
            "robot": robot,
            "state_names": list(state_names),
            "action_names": list(action_names),
            "config": self.config(),
            "state_dict": {k: v.detach().cpu() for k, v in self.state_dict().items()},
            # a JSON round trip keeps extra loadable with weights_only=True (plain numbers, strings, lists)
            "extra": json.loads(json.dumps(dict(extra or {}), default=_plain)),
        }
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".partial")
        torch.save(payload, tmp)
        tmp.replace(path)  # a reader never sees half a checkpoint
        self.robot, self.state_names, self.action_names = robot, state_names, action_names
        self.extra = payload["extra"]

    @classmethod
    def load(
        cls,
        path,
        *,
        robot: str | None = None,
        state_dim: int | None = None,
        action_dim: int | None = None,
        map_location="cpu",
    ) -> NeuralODE:
        """Load a checkpoint written by :meth:`save`, refusing one that does not fit.

        Args:
            path: checkpoint file.
            robot: if given, the robot the checkpoint must be for.
            state_dim: if given, the state dimension it must have.
            action_dim: if given, the input dimension it must have.
            map_location: device to load onto.

        Raises:
            FileNotFoundError: if ``path`` does not exist.
            ValueError: if it is not a Neural ODE checkpoint, or its robot, dimensions or software
                version (major.minor) do not match.
        """
        path = Path(path)
        if not path.exists():
            raise FileNotFoundError(f"no checkpoint at {path}")
        try:
            payload = torch.load(path, map_location=map_location, weights_only=True)
        except Exception as err:  # pickle, zip and torch errors alike: chained for debugging, kept out of the message
            raise ValueError(
                f"{path} is not a readable checkpoint: not a file written by softsim train or NeuralODE.save, "
                "or truncated or corrupt"
            ) from err
        if not isinstance(payload, dict) or payload.get("format") != CHECKPOINT_FORMAT:
            raise ValueError(f"{path} is not a softsim Neural ODE checkpoint")
        if payload.get("format_version") != CHECKPOINT_VERSION:
            raise ValueError(
                f"{path} has checkpoint format {payload.get('format_version')!r}, this softsim "
                f"reads {CHECKPOINT_VERSION}"
            )
        mine, theirs = _software_version(), str(payload.get("software_version"))
        if not _same_release(mine, theirs):
            raise ValueError(
                f"{path} was written by softsim {theirs}, this is softsim {mine}: retrain, or load "
                f"it with softsim {'.'.join(theirs.split('.')[:2])}.x"
            )
        if robot is not None and payload["robot"] != robot:
            raise ValueError(f"{path} is a model of robot {payload['robot']!r}, not {robot!r}")
        cfg = payload["config"]
        for name, want in (("state_dim", state_dim), ("action_dim", action_dim)):
            if want is not None and cfg[name] != want:
                raise ValueError(f"{path} has {name} {cfg[name]}, expected {want}")
        model = cls(
            cfg["state_dim"],
            cfg["action_dim"],
            dt=cfg["dt"],
            hidden=tuple(cfg["hidden"]),
            solver=cfg["solver"],
            substeps=cfg["substeps"],
            rtol=cfg["rtol"],
            atol=cfg["atol"],
            invariant=tuple(cfg.get("invariant", ())),
        )
        model.load_state_dict(payload["state_dict"])
        model.to(map_location)
        model.robot = payload["robot"]
        model.state_names = tuple(payload["state_names"])
        model.action_names = tuple(payload["action_names"])
        model.extra = payload["extra"]
        return model


def _plain(value):
    if hasattr(value, "tolist"):  # numpy and torch scalars and arrays
        return value.tolist()
    raise TypeError(f"extra holds a {type(value).__name__}, which a checkpoint cannot store; use plain values")


def _torchdiffeq_solvers(solver: str) -> None:
    try:
        from torchdiffeq._impl.odeint import SOLVERS
    except ImportError:
        raise ValueError(
            f"solver {solver!r} needs torchdiffeq (pip install torchdiffeq); 'rk4' works without it"
        ) from None
    names = sorted(set(SOLVERS) - {"scipy_solver"})
    if solver not in names:
        raise ValueError(f"solver must be 'rk4' or a torchdiffeq method ({', '.join(names)}), got {solver!r}")
