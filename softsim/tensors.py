"""Torch tensors over a simulator's device arrays: what the plants' ``step_torch`` lanes share.

A plant's state lives in Warp arrays on its device. ``wp.to_torch`` views such an array as a torch tensor
on the same device without a copy, so a plant can take its actions and give its observations as torch
tensors that never pass through the host on CUDA. This module holds the few helpers those lanes share:
telling a tensor from a host array without importing torch, the namespace (``numpy`` or ``torch``) that
computes on an array where it lives, and a checked upload of a tensor into a Warp array.

Torch is imported only when a tensor is met.
"""

from __future__ import annotations

import numpy as np

__all__ = ["host", "is_tensor", "namespace", "torch_like", "view", "write"]


def is_tensor(values) -> bool:
    """True for a torch tensor (checked without importing torch)."""
    return type(values).__module__.startswith("torch") and hasattr(values, "detach")


def namespace(values):
    """``torch`` for a tensor, ``numpy`` otherwise: the module whose functions compute where the values live."""
    if is_tensor(values):
        import torch

        return torch
    return np


def host(values) -> np.ndarray:
    """A numpy view or copy of ``values`` on the host (a copy from a CUDA tensor; for drawing and messages)."""
    if is_tensor(values):
        return values.detach().cpu().numpy()
    return np.asarray(values)


def torch_like(values, like):
    """``values`` (host data) as a tensor of ``like``'s dtype on ``like``'s device (an upload on CUDA)."""
    import torch

    return torch.as_tensor(np.asarray(values), dtype=like.dtype, device=like.device)


def view(arr):
    """The Warp array ``arr`` as a torch tensor on its device, sharing its memory (vector types add an axis).

    A uint32 array (a random stream) is viewed as int32 of the same bits: torch cannot index uint32.
    """
    from softsim.device import warp

    wp = warp()
    tensor = wp.to_torch(arr)
    if arr.dtype == wp.uint32:
        import torch

        tensor = tensor.view(torch.int32)
    return tensor


def write(arr, values, what: str) -> None:
    """Copy the tensor ``values`` into the Warp array ``arr`` on the device (converting the dtype).

    Raises:
        ValueError: ``values`` is on another device or its shape is not the array's; the message names
            ``what``.
    """
    target = view(arr)
    if values.device != target.device:
        raise ValueError(f"{what} is on {values.device}, the simulation on {target.device}: move it there first")
    if tuple(values.shape) != tuple(target.shape):
        raise ValueError(f"{what} must have shape {tuple(target.shape)}, got {tuple(values.shape)}")
    target.copy_(values)
