"""What a rollout carries and returns: :class:`State` and :class:`RolloutResult`."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Dict, NamedTuple, Optional, Tuple

import torch

__all__ = ["State", "RolloutResult", "RECORDABLE", "STATE_FIELDS", "as_state"]

#: The fields of a :class:`State`, in order.
STATE_FIELDS = ("x", "v", "C", "F", "Jp")
#: Names :func:`torchmpm.simulator.rollout.rollout` can record.
RECORDABLE = STATE_FIELDS + ("observation", "activation")


class _Fields(NamedTuple):
    x: torch.Tensor
    v: torch.Tensor
    C: torch.Tensor
    F: torch.Tensor


class State(_Fields):
    """Particle state of a batch of scenes.

    A :class:`State` is the 4-tuple ``(x, v, C, F)`` that :func:`torchmpm.mpm_step`
    takes positionally (``mpm_step(*state, ...)``, ``for t in state``), plus the
    attribute ``Jp``, snow's plastic volume ratio, which is not a tuple entry so that
    every scene without snow keeps the 4-tuple. ``State(*step_output)`` takes both a
    step's ``(x, v, C, F)`` and its ``(x, v, C, F, Jp)``.

    Rebuilding a state from its tuple entries (``State(*state)``,
    ``State(*(f(t) for t in state))``) drops ``Jp``: use :meth:`map` or
    :meth:`fields`. A :class:`~torchmpm.Simulator` with snow refuses a state without
    ``Jp``, so a dropped one is an error, not a silent reset.

    Attributes:
        x: ``[B, N, dim]`` positions.
        v: ``[B, N, dim]`` velocities.
        C: ``[B, N, dim, dim]`` APIC affine velocity matrices.
        F: ``[B, N, dim, dim]`` deformation gradients.
        Jp: ``[B, N]`` snow's plastic volume ratio (docs/physics.md), or None: a
            :class:`~torchmpm.Simulator` sets it exactly when a particle is snow.
    """

    Jp: Optional[torch.Tensor] = None

    def __new__(cls, x: torch.Tensor, v: torch.Tensor, C: torch.Tensor, F: torch.Tensor,
                Jp: Optional[torch.Tensor] = None) -> "State":
        self = super().__new__(cls, x, v, C, F)
        if Jp is not None:
            self.Jp = Jp
        return self

    def __getnewargs__(self):
        return tuple(self) + (self.Jp,)

    def __repr__(self) -> str:
        return super().__repr__()[:-1] + f", Jp={self.Jp!r})"

    def _replace(self, **changes) -> "State":
        fields = dict(zip(STATE_FIELDS, self.fields()))
        fields.update(changes)
        return State(**fields)

    def fields(self) -> Tuple[Optional[torch.Tensor], ...]:
        """``(x, v, C, F, Jp)``, ``Jp`` possibly None: everything a step carries."""
        return tuple(self) + (self.Jp,)

    @property
    def batch_size(self) -> int:
        return self.x.shape[0]

    @property
    def n_particles(self) -> int:
        return self.x.shape[1]

    @property
    def dim(self) -> int:
        return self.x.shape[2]

    def map(self, fn: Callable[[torch.Tensor], torch.Tensor]) -> "State":
        """``fn`` applied to each field, ``Jp`` included when present."""
        return State(*(None if t is None else fn(t) for t in self.fields()))

    def detach(self) -> "State":
        """The same state cut from the autograd graph (e.g. to continue a rollout in chunks)."""
        return self.map(torch.Tensor.detach)


def as_state(value) -> State:
    """``value`` itself if a :class:`State` (its ``Jp`` kept), else ``State(*value)`` from a 4- or 5-tuple."""
    return value if isinstance(value, State) else State(*value)


@dataclass
class RolloutResult:
    """What a rollout returns.

    Attributes:
        state: the final :class:`State`.
        trajectory: recorded state fields, ``name -> [T, B, ...]``; entry ``i`` is the
            value *after* step ``i`` (so ``trajectory["x"][-1]`` is ``state.x``).
        observations: ``[T, B, obs_dim]`` observation fed to the controller at step
            ``i`` (computed from the state *before* step ``i``), if recorded.
        activations: ``[T, B, n_actuators]`` activation applied at step ``i``, if recorded.
        steps: ``T``.
    """

    state: State
    trajectory: Dict[str, torch.Tensor] = field(default_factory=dict)
    observations: Optional[torch.Tensor] = None
    activations: Optional[torch.Tensor] = None
    steps: int = 0

    def __getitem__(self, name: str) -> torch.Tensor:
        """``result["x"]`` is ``result.trajectory["x"]``; also ``"observation"``/``"activation"``."""
        if name == "observation" and self.observations is not None:
            return self.observations
        if name == "activation" and self.activations is not None:
            return self.activations
        if name not in self.trajectory:
            raise KeyError(f"{name!r} was not recorded; pass record=({name!r}, ...) to rollout "
                           f"(recorded: {sorted(self.trajectory)})")
        return self.trajectory[name]
