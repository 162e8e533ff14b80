"""The interface SBMPC rolls out: a batched, torch-based dynamics model."""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import torch


@runtime_checkable
class DynamicsModel(Protocol):
    """A model that predicts K candidate trajectories in one batched call.

    Implemented by the Neural ODE (``control.node``) and by the simulator adapter (an oracle rolled out
    in Warp), so the controller treats the learned model and the simulator alike.

    Attributes:
        state_dim: n, the length of a state vector.
        action_dim: m, the length of an input vector.
        dt: the control period [s] between consecutive predicted states.
    """

    state_dim: int
    action_dim: int
    dt: float

    def rollout(self, x0, U):
        """Predict states.

        Args:
            x0: ``(K, n)`` torch tensor, the current state of each candidate.
            U: ``(K, H, m)`` torch tensor, the input sequences.

        Returns:
            ``(K, H, n)`` torch tensor: ``X[:, k]`` is the state after applying ``U[:, k]``.
        """
        ...


def parameter_versions(model) -> tuple:
    """A key that changes whenever a model's parameters or buffers change: each one's storage address and
    torch's in-place version counter (an optimiser step, ``load_state_dict`` or ``.to(device)`` changes it).

    Looks through wrappers that hold the module as ``.model``; ``()`` for a model that is no ``nn.Module``.
    """
    return versions_of(parameter_tensors(model))


def parameter_tensors(model) -> list[torch.Tensor]:
    """The parameters and buffers :func:`parameter_versions` reads, each once (through ``.model`` wrappers)."""
    while not isinstance(model, torch.nn.Module) and hasattr(model, "model"):
        model = model.model
    if not isinstance(model, torch.nn.Module):
        return []
    # The module tree's own dicts, walked directly: ``parameters()`` and ``buffers()`` build prefixed names
    # and memo sets, several times the cost of reading the counters (a controller asks every period).
    out, seen, stack = [], set(), [model]
    while stack:
        module = stack.pop()
        for t in (*module._parameters.values(), *module._buffers.values()):
            if t is not None and id(t) not in seen:
                seen.add(id(t))
                out.append(t)
        stack.extend(reversed([m for m in module._modules.values() if m is not None]))
    return out


def versions_of(tensors) -> tuple:
    """``(data_ptr, in-place version)`` of each tensor: what :func:`parameter_versions` compares."""
    return tuple((t.data_ptr(), t._version) for t in tensors)
