"""The actuation stress of the per-particle model in ATen operations: the reference of
``csrc/include/torchmpm/actuation.h``.

It is also the path wherever the compiled op does not apply (CUDA, a tensor
``strength``, ``torch.compile``, functorch transforms) and the one a double
backward differentiates; :mod:`torchmpm.ops.actuation_op` chooses between them.
The model it evaluates (channels, basis matrices, :func:`torchmpm.actuation.pad_channels`)
is :mod:`torchmpm.actuation`.
"""
from __future__ import annotations

import torch

__all__ = ["actuation_stress"]


def actuation_stress(activation: torch.Tensor, channel: torch.Tensor, basis: torch.Tensor,
                     strength: float = 1.0) -> torch.Tensor:
    """Material-space stress ``S_p = strength * sum_k a[channel[p, k]] basis[p, k]``, twice differentiable.

    Args:
        activation: ``[B, n_actuators]``.
        channel: ``[N, m]`` long, padded by :func:`torchmpm.actuation.pad_channels`
            (unused slots = ``n_actuators``).
        basis: ``[N, m, dim, dim]``.
        strength: a number or a tensor.
    Returns:
        ``[B, N, dim, dim]`` in ``activation``'s dtype, differentiable in ``activation`` and ``basis``.
    """
    (B, _), (N, m) = activation.shape, channel.shape
    a_pad = torch.nn.functional.pad(activation, (0, 1))  # the always-zero column n_actuators
    a = a_pad.index_select(1, channel.reshape(-1)).view(B, N, m)  # a[channel[p, k]]
    basis = basis.to(activation.dtype)
    if m == 1:  # one slot per particle (uniaxial, pneumatic): a product, no sum over slots
        S = a.view(B, N, 1, 1) * basis[:, 0]
    else:
        S = torch.einsum("bnm,nmij->bnij", a, basis)
    return S if strength == 1.0 else strength * S  # x * 1 == x: skipping it changes no bit
