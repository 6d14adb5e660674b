"""Free rigid bodies, two-way coupled to the particles (docs/physics.md, "Free rigid bodies").

- :class:`RigidBody`: a bounded collider shape with a mass (or density) and an inertia.
- :class:`RigidBodies`: a scene's bodies, their initial :class:`BodyState`, how they advance
  from a step's impulses (Newton-Euler, :mod:`.dynamics`) and touch walls, colliders and each
  other (:mod:`.contact`).
- :func:`coupled_step`: one step of particles and bodies together.
"""
from .body import RigidBody
from .contact import ContactSettings
from .dynamics import angular_momentum
from .state import BodyState
from .system import LightBodyWarning, ReferenceStep, RigidBodies, coupled_rollout, coupled_step

__all__ = ["RigidBody", "RigidBodies", "BodyState", "ContactSettings", "LightBodyWarning", "ReferenceStep",
           "coupled_step", "coupled_rollout", "angular_momentum"]
