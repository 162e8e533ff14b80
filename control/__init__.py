"""Learned models and the generic controller: Neural ODE, SBMPC, adaptive CBF, reciprocal mapping."""
