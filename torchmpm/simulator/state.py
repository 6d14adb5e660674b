"""What a rollout carries and returns: :class:`State` and :class:`RolloutResult`."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Dict, NamedTuple, Optional, Tuple

import torch

from ..bodies.state import BodyState

__all__ = ["State", "RolloutResult", "RECORDABLE", "STATE_FIELDS", "BODY_FIELDS", "as_state"]

#: The fields of a :class:`State`, in order.
STATE_FIELDS = ("x", "v", "C", "F", "Jp")
#: The fields of a :class:`State`'s free-body state (:class:`torchmpm.bodies.BodyState`), in order.
BODY_FIELDS = ("t", "Q", "u", "w", "contact")
#: Names :func:`torchmpm.simulator.rollout.rollout` can record (``"bodies"``: the free bodies' poses and velocities).
RECORDABLE = STATE_FIELDS + ("bodies", "observation", "activation")


class _Fields(NamedTuple):
    x: torch.Tensor
    v: torch.Tensor
    C: torch.Tensor
    F: torch.Tensor


class State(_Fields):
    """Particle state of a batch of scenes, and the state of their free rigid bodies.

    A :class:`State` is the 4-tuple ``(x, v, C, F)`` that :func:`torchmpm.mpm_step`
    takes positionally (``mpm_step(*state, ...)``, ``for t in state``), plus two
    attributes that are not tuple entries, so that every scene without them keeps the
    4-tuple: ``Jp``, snow's plastic volume ratio, and ``bodies``, the
    :class:`torchmpm.bodies.BodyState` of a scene with free rigid bodies
    (``Simulator(..., bodies=...)``). ``State(*step_output)`` takes both a step's
    ``(x, v, C, F)`` and its ``(x, v, C, F, Jp)``; ``State(*state.fields())`` rebuilds
    any state, bodies included.

    Rebuilding a state from its tuple entries (``State(*state)``,
    ``State(*(f(t) for t in state))``) drops ``Jp`` and ``bodies``: use :meth:`map`
    or :meth:`fields`. A :class:`~torchmpm.Simulator` with snow (with bodies) refuses a
    state without ``Jp`` (without ``bodies``), so a dropped one is an error, not a
    silent reset.

    Attributes:
        x: ``[B, N, dim]`` positions.
        v: ``[B, N, dim]`` velocities.
        C: ``[B, N, dim, dim]`` APIC affine velocity matrices.
        F: ``[B, N, dim, dim]`` deformation gradients.
        Jp: ``[B, N]`` snow's plastic volume ratio (docs/physics.md), or None: a
            :class:`~torchmpm.Simulator` sets it exactly when a particle is snow.
        bodies: the free bodies' :class:`~torchmpm.bodies.BodyState` (``t [B, nb, dim]``,
            ``Q [B, nb, dim, dim]``, ``u [B, nb, dim]``, ``w [B, nb, 1 or 3]``, the contact
            solve's warm start ``contact [B, Nc, 1 + dim]`` or None), or None: a
            :class:`~torchmpm.Simulator` sets it exactly when it has bodies.
    """

    Jp: Optional[torch.Tensor] = None
    bodies: Optional[BodyState] = None

    def __new__(cls, x: torch.Tensor, v: torch.Tensor, C: torch.Tensor, F: torch.Tensor,
                Jp: Optional[torch.Tensor] = None, *body: Optional[torch.Tensor],
                bodies: Optional[BodyState] = None) -> "State":
        self = super().__new__(cls, x, v, C, F)
        if body:
            # The flat form of fields(): t, Q, u, w and contact after Jp.
            if bodies is not None or len(body) not in (4, 5):
                raise TypeError(f"State takes the body state as bodies=BodyState(...) or as the 4 or 5 fields "
                                f"{BODY_FIELDS} after Jp, got {len(body)} more positional values"
                                + (" and bodies=" if bodies is not None else ""))
            bodies = None if body[0] is None else BodyState(*body)
        if bodies is not None and not isinstance(bodies, BodyState):
            raise TypeError(f"State.bodies must be a torchmpm.bodies.BodyState or None, got {type(bodies).__name__}")
        if Jp is not None:
            self.Jp = Jp
        if bodies is not None:
            self.bodies = bodies
        return self

    def __getnewargs__(self):
        return self.fields()

    def __repr__(self) -> str:
        return super().__repr__()[:-1] + f", Jp={self.Jp!r}" + ("" if self.bodies is None else
                                                                f", bodies={self.bodies!r}") + ")"

    def _replace(self, **changes) -> "State":
        fields = dict(zip(STATE_FIELDS, self.fields()))
        fields["bodies"] = self.bodies
        fields.update(changes)
        return State(**fields)

    def fields(self) -> Tuple[Optional[torch.Tensor], ...]:
        """``(x, v, C, F, Jp)``, ``Jp`` possibly None, then with free bodies their ``(t, Q, u, w, contact)``
        (``contact`` possibly None): everything a step carries. ``State(*fields)`` rebuilds the state."""
        return tuple(self) + (self.Jp,) + (() if self.bodies is None else tuple(self.bodies))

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
        """``fn`` applied to each field, ``Jp`` and the body state included when present."""
        return State(*(None if t is None else fn(t) for t in self.fields()))

    def detach(self) -> "State":
        """The same state cut from the autograd graph (e.g. to continue a rollout in chunks)."""
        return self.map(torch.Tensor.detach)


def as_state(value) -> State:
    """``value`` itself if a :class:`State` (its ``Jp`` and bodies kept), else ``State(*value)`` from a 4- or
    5-tuple (or :meth:`State.fields`)."""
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
        bodies: the free bodies' poses and velocities after each step, a
            :class:`~torchmpm.bodies.BodyState` of ``[T, B, nb, ...]`` tensors (``contact`` None),
            if recorded (``record=("bodies",)``).
        steps: ``T``.
    """

    state: State
    trajectory: Dict[str, torch.Tensor] = field(default_factory=dict)
    observations: Optional[torch.Tensor] = None
    activations: Optional[torch.Tensor] = None
    steps: int = 0
    bodies: Optional[BodyState] = None

    def __getitem__(self, name: str):
        """``result["x"]`` is ``result.trajectory["x"]``; also ``"observation"``/``"activation"``/``"bodies"``."""
        if name == "observation" and self.observations is not None:
            return self.observations
        if name == "activation" and self.activations is not None:
            return self.activations
        if name == "bodies" and self.bodies is not None:
            return self.bodies
        if name not in self.trajectory:
            raise KeyError(f"{name!r} was not recorded; pass record=({name!r}, ...) to rollout "
                           f"(recorded: {sorted(self.trajectory)})")
        return self.trajectory[name]
