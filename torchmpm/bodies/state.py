"""The state of a scene's free rigid bodies: pose and velocity per body and batch element."""
from __future__ import annotations

from typing import Callable, NamedTuple, Optional

import torch


class BodyState(NamedTuple):
    """Pose and velocity of ``nb`` free bodies over a batch of ``B`` scenes.

    Attributes:
        t: ``[B, nb, dim]`` centres of mass (world).
        Q: ``[B, nb, dim, dim]`` rotations (columns: the body axes in world coordinates).
        u: ``[B, nb, dim]`` linear velocities.
        w: ``[B, nb, 1]`` (2D) or ``[B, nb, 3]`` (3D) angular velocities (world).
        contact: ``[B, Nc, 1 + dim]`` the last step's contact impulses (normal, then tangential), the
            warm start of the next step's contact solve (docs/physics.md, "Contact"); None before
            the first step.
    """

    t: torch.Tensor
    Q: torch.Tensor
    u: torch.Tensor
    w: torch.Tensor
    contact: Optional[torch.Tensor] = None

    @property
    def batch_size(self) -> int:
        return self.t.shape[0]

    @property
    def n_bodies(self) -> int:
        return self.t.shape[1]

    @property
    def dim(self) -> int:
        return self.t.shape[2]

    def map(self, fn: Callable[[torch.Tensor], torch.Tensor]) -> "BodyState":
        """The state with ``fn`` applied to each field."""
        return BodyState(*(None if f is None else fn(f) for f in self))

    def detach(self) -> "BodyState":
        return self.map(torch.Tensor.detach)
