"""The reciprocal mapping M: from a chosen prediction back to the input sequence that produced it.

SBMPC rolls out candidate ``i`` of ``U`` into prediction ``i`` of ``X``; the safety filter picks a
prediction, and the controller must apply the inputs *paired* with it. :class:`ReciprocalMapping` keeps that
pairing explicit and one-to-one (a permutation of indices, the identity by default), checks the shapes, and
answers ``inverse(prediction_index) -> input sequence``. An index pairing costs nothing: no search over
inputs, and no inversion of the model.
"""

from __future__ import annotations

import torch

__all__ = ["ReciprocalMapping"]


class ReciprocalMapping:
    """An explicit one-to-one pairing of K predictions with K input sequences.

    Call :meth:`bind` once per control period with the predictions ``X`` (K, H, n) and the inputs
    ``U`` (K, H, m); then :meth:`inverse` and :meth:`first_input` give the inputs of a prediction.
    Tensors are held by reference, not copied.
    """

    def __init__(self):
        self.predictions: torch.Tensor | None = None
        """``X`` of the bound period, shape (K, H, n)."""
        self.inputs: torch.Tensor | None = None
        """``U`` of the bound period, shape (K, H, m)."""
        self.pairing: torch.Tensor | None = None
        """``(K,)`` long: prediction ``i`` was produced by input sequence ``pairing[i]``."""
        self._inverse_pairing: torch.Tensor | None = None

    @property
    def count(self) -> int:
        """K, the number of bound pairs (0 before the first :meth:`bind`)."""
        return 0 if self.predictions is None else int(self.predictions.shape[0])

    def bind(self, predictions: torch.Tensor, inputs: torch.Tensor, pairing: torch.Tensor | None = None) -> None:
        """Pair predictions with input sequences for this period.

        Args:
            predictions: ``X`` (K, H, n).
            inputs: ``U`` (K, H, m).
            pairing: optional ``(K,)`` permutation of ``0..K-1``, prediction ``i`` <- inputs ``pairing[i]``;
                ``None`` is the identity (the order the rollout keeps).

        Raises:
            ValueError: if the shapes disagree or ``pairing`` is not a permutation of ``0..K-1``.
        """
        if predictions.ndim != 3 or inputs.ndim != 3:
            raise ValueError(
                f"predictions and inputs must be (K, H, n) and (K, H, m), got {tuple(predictions.shape)} "
                f"and {tuple(inputs.shape)}"
            )
        if predictions.shape[:2] != inputs.shape[:2]:
            raise ValueError(
                f"predictions {tuple(predictions.shape)} and inputs {tuple(inputs.shape)} must agree on (K, H)"
            )
        K = predictions.shape[0]
        if pairing is None:
            perm = inv = None
        else:
            perm = torch.as_tensor(pairing, device=predictions.device)
            if perm.shape != (K,) or perm.dtype.is_floating_point or perm.dtype == torch.bool:
                raise ValueError(f"pairing must be an integer tensor of shape ({K},), got {tuple(perm.shape)}")
            perm = perm.long()
            if not torch.equal(torch.sort(perm).values, torch.arange(K, device=perm.device)):
                raise ValueError(f"pairing must be a permutation of 0..{K - 1} (one-to-one)")
            inv = torch.empty_like(perm)
            inv[perm] = torch.arange(K, device=perm.device)
        self.predictions, self.inputs, self.pairing, self._inverse_pairing = predictions, inputs, perm, inv

    def _index(self, name: str, i) -> int:
        if self.predictions is None:
            raise ValueError("nothing is bound: call bind(predictions, inputs) first")
        K = self.count
        if isinstance(i, torch.Tensor):
            if i.numel() != 1:
                raise ValueError(f"{name} must be a single index, got a tensor of shape {tuple(i.shape)}")
            i = i.item()
        if isinstance(i, bool) or not float(i).is_integer() or not 0 <= int(i) < K:
            raise ValueError(f"{name} must be an integer in [0, {K}), got {i!r}")
        return int(i)

    def input_index(self, prediction_index) -> int:
        """The index of the input sequence paired with prediction ``prediction_index``."""
        i = self._index("prediction_index", prediction_index)
        return i if self.pairing is None else int(self.pairing[i])

    def prediction_index(self, input_index) -> int:
        """The index of the prediction produced by input sequence ``input_index``."""
        i = self._index("input_index", input_index)
        return i if self._inverse_pairing is None else int(self._inverse_pairing[i])

    def inverse(self, prediction_index) -> torch.Tensor:
        """``M(f)``: the input sequence ``(H, m)`` paired with prediction ``prediction_index``."""
        return self.inputs[self.input_index(prediction_index)]

    def forward(self, input_index) -> torch.Tensor:
        """The prediction ``(H, n)`` of input sequence ``input_index``."""
        return self.predictions[self.prediction_index(input_index)]

    def first_input(self, prediction_index) -> torch.Tensor:
        """The input ``(m,)`` to apply now: the first entry of :meth:`inverse`."""
        return self.inverse(prediction_index)[0]

    def first_input_at(self, prediction_index: torch.Tensor) -> torch.Tensor:
        """:meth:`first_input` for a 0-d integer tensor on the bound tensors' device, without a host round trip.

        The index is not range-checked (that would need its value on the host): pass one the filter chose
        among the bound candidates.
        """
        if self.predictions is None:
            raise ValueError("nothing is bound: call bind(predictions, inputs) first")
        i = prediction_index.reshape(1)
        if self.pairing is not None:
            i = self.pairing.index_select(0, i)
        return self.inputs.index_select(0, i)[0, 0]
