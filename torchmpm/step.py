"""The public step, :func:`mpm_step`: validation, then the compiled kernels."""
from __future__ import annotations

from typing import List, Optional, Sequence, Tuple, Union

import torch

from .ops import extension, step_op, validate  # step_op registers the op's autograd and fake kernels
from . import colliders as _colliders
from .materials.step_args import MaterialArgs, needs_positive_det, normalize_materials
from .ops.field_args import normalize_fields
from .ops.viscosity_arg import normalize_viscosity
from .materials import MATERIALS, MaterialLike
from .materials.values import split_viscosity

_check_finite = False


def set_check_finite(enabled: bool) -> None:
    """Opt in (or out) of checking every step's output for non-finite or inverted state.

    When enabled, :func:`mpm_step` raises ``FloatingPointError`` naming how many
    particles and the first one whose new state has a NaN/inf or is inverted:
    ``det F <= 0`` under neo-Hookean, fluid, sand or von Mises (whose stress or
    return map needs it), ``Jp <= 0`` under snow. It costs a device
    synchronisation per step.
    """
    global _check_finite
    _check_finite = bool(enabled)


def _finite_check(mats: MaterialArgs, x, v, C, F, Jp=None) -> None:
    with torch.no_grad():
        bad = ~(torch.isfinite(x).all(-1) & torch.isfinite(v).all(-1) & torch.isfinite(C).flatten(-2).all(-1)
                & torch.isfinite(F).flatten(-2).all(-1))
        positive = needs_positive_det(mats)
        if positive is not False:
            bad |= positive & ~(torch.linalg.det(F) > 0)
        if "snow" in mats.present and Jp is not None:
            snow = True if mats.ids is None else mats.ids == MATERIALS.index("snow")
            bad |= snow & ~(Jp > 0)
        if bool(bad.any()):
            N = x.shape[1]
            flat = int(torch.nonzero(bad.reshape(-1))[0, 0])
            name = mats.name if mats.ids is None else MATERIALS[int(mats.ids.reshape(-1)[flat])]
            raise FloatingPointError(
                f"torchmpm.mpm_step: {int(bad.sum())} particle(s) have non-finite state or det F <= 0 (inverted, "
                f"under neo_hookean, fluid, sand or von_mises) or Jp <= 0 (inverted snow) after the step (first: "
                f"particle {flat % N} of batch {flat // N}, material {name!r})")


def _results(out: tuple, mats: MaterialArgs) -> tuple:
    # The op's (x, v, C, F, Jp, F_trial) as mpm_step returns them: (x, v, C, F), and Jp when given.
    return out[:4] if mats.Jp is None else out[:5]


def _material_inputs(mats: MaterialArgs, x: torch.Tensor) -> tuple:
    # The op's (material_id, plastic, Jp), of any strides (the op makes them dense).
    return mats.ids, mats.plastic(x), mats.Jp


def mpm_step(
    x: torch.Tensor,
    v: torch.Tensor,
    C: torch.Tensor,
    F: torch.Tensor,
    *,
    mass: Union[torch.Tensor, float],
    volume: Union[torch.Tensor, float],
    mu: Union[torch.Tensor, float],
    lam: Union[torch.Tensor, float],
    actuation: Optional[torch.Tensor] = None,
    dx: float,
    dt: float,
    grid_res: Union[int, Sequence[int]],
    gravity: Sequence[float],
    bound: int = 3,
    friction: float = 0.0,
    material: Union[MaterialLike, torch.Tensor] = "neo_hookean",
    colliders=None,
    yield_stress: Union[torch.Tensor, float, None] = None,
    friction_angle: Union[torch.Tensor, float, None] = None,
    theta_c: Union[torch.Tensor, float, None] = None,
    theta_s: Union[torch.Tensor, float, None] = None,
    xi: Union[torch.Tensor, float, None] = None,
    Jp: Optional[torch.Tensor] = None,
    viscosity: Union[torch.Tensor, float, None] = None,
    field: Optional[torch.Tensor] = None,
    field_friction: Union[torch.Tensor, float, None] = None,
    field_contact_distance: Optional[float] = None,
) -> Tuple[torch.Tensor, ...]:
    """One differentiable MLS-MPM step (docs/physics.md), on the CPU or CUDA.

    Args:
        x: ``[B, N, dim]`` particle positions, dim 2 or 3.
        v: ``[B, N, dim]`` particle velocities.
        C: ``[B, N, dim, dim]`` affine velocity fields.
        F: ``[B, N, dim, dim]`` deformation gradients.
        mass, volume: ``[N]`` or ``[B, N]`` particle mass and initial volume.
        mu, lam: ``[N]`` or ``[B, N]`` Lamé parameters.
        actuation: ``[B, N, dim, dim]`` material-space actuation stress S_p, or None.
        dx: grid spacing; node i sits at ``i * dx``.
        dt: time step.
        grid_res: nodes per axis (int or dim ints).
        gravity: dim floats.
        bound: wall thickness in cells.
        friction: wall friction coefficient >= 0; ``float("inf")`` for sticky walls.
        material: the model of every particle: a material value of
            :mod:`torchmpm.materials` for all (``Sand(friction_angle=30)``,
            ``NeoHookean()``, ...; its own parameters count as given, and giving one
            again as a keyword is an error), or a model's name (``"neo_hookean"``,
            ``"fixed_corotated"``, ``"linear"``, ``"fluid"``, ``"snow"``, ``"sand"``,
            ``"von_mises"``, also ``"sand:friction_angle=30"``) or id, or an integer
            tensor of ids ``[N]`` or ``[B, N]``, one per particle (docs/physics.md
            "Material per particle"). The fluid ignores ``mu`` (``lam`` is its bulk
            stiffness).
        colliders: a :class:`torchmpm.colliders.Collider` or a list of them, applied in
            order after the grid update and before the walls (their pose and velocity
            get gradients), or None.
        yield_stress: ``[N]``, ``[B, N]`` or a number: von Mises' ``tau_Y`` > 0, the
            bound on the Frobenius norm of the deviatoric Kirchhoff stress.
            Required where von Mises is used.
        friction_angle: ``[N]``, ``[B, N]`` or a number: sand's friction angle
            ``phi`` in degrees, in (0, 90). Required where sand is used.
        theta_c, theta_s, xi: ``[N]``, ``[B, N]`` or numbers: snow's critical
            compression and stretch and hardening coefficient (defaults
            ``torchmpm.materials.PARAM_DEFAULTS``).
        Jp: ``[N]`` or ``[B, N]``: snow's plastic volume ratio at the start of the
            step (1 at rest), the state snow carries. Required where snow is used;
            other models leave it unchanged.
        viscosity: ``[N]``, ``[B, N]``, a number or None: a Kelvin-Voigt viscosity
            ``eta_p >= 0`` (Pa s) per particle, for every model (with the fluid: a
            Newtonian liquid). It adds the viscous Kirchhoff stress
            ``2 eta_p J_p D_p`` (``D_p = (C_p + C_p^T) / 2`` from the step's input
            ``C``, ``J_p = det F_p``) to the particle's ``P_p F_p^T`` in the affine
            momentum, damping deformation rates; its shear viscosity is ``eta_p``,
            its bulk viscosity ``2 eta_p / dim``. It gets gradients like ``mu``.
            None (the default) is no viscous term; explicit viscosity tightens the
            time step (:func:`torchmpm.physics.check_stability` takes it).
        field: ``[N]`` or ``[B, N]`` integer field index per particle in ``[0, K)``, at most 16
            fields (docs/physics.md, "Multi-field contact"): each field (body) has a grid
            velocity field of its own, and the fields meet through a Coulomb contact at the
            nodes they share, with equal and opposite impulses. None (the default) is the
            single-field step; one field (``K = 1``) is the same step, bitwise.
        field_friction: the pairs' friction coefficients ``>= 0``: a number for every pair, a
            0-dim tensor, or a ``[K, K]`` symmetric tensor (``inf`` entries: sticky; the diagonal
            unused); tensors get gradients (``[K, K]``: in the entries ``[k, l]``, ``k < l``, that
            the step reads). None is frictionless. Needs ``field``.
        field_contact_distance: the gap criterion's distance ``h >= 0``: two fields touch at a
            node only where their mass-weighted positions there are at most ``h`` apart along
            the contact normal. Default ``dx``; ``inf`` turns the criterion off. Needs ``field``.

    Returns:
        ``(x, v, C, F)`` after the step, same shapes, and when ``Jp`` is given also
        the new ``Jp`` ``[B, N]``: ``(x, v, C, F, Jp)``. Plastic models return F
        after their return map. Gradients flow to every tensor input (the plastic
        parameters and Jp included) through the hand-derived backward, which
        recomputes the grid from the saved inputs (and, for plastic models, G2P's
        trial F*). The step has no second derivative: a double backward raises.

    Raises:
        ValueError: bad shapes or parameters, unknown materials, a missing
            parameter or Jp a model needs, or a particle whose stencil leaves
            the grid (with how many and which).
        ExtensionError: the compiled kernels are not built (or stale); the error
            says how to build them.

    The step does not check the time step against the CFL condition (that would
    cost a host synchronisation per step and break ``torch.compile``): call
    :func:`torchmpm.physics.check_stability` once before a rollout, as
    :class:`torchmpm.Simulator` does.
    """
    if not extension.available():
        extension.require("torchmpm.mpm_step")
    material, viscosity = split_viscosity(material, viscosity)  # a material value's own viscosity
    cfg, mass, volume, mu, lam, actuation, mats = validate.normalize_step(
        x, v, C, F, mass, volume, mu, lam, actuation, dx=dx, dt=dt, grid_res=grid_res, gravity=gravity,
        bound=bound, friction=friction, material=material, yield_stress=yield_stress,
        friction_angle=friction_angle, theta_c=theta_c, theta_s=theta_s, xi=xi, Jp=Jp)
    eta = normalize_viscosity(viscosity, x, validate.per_particle)
    fields = normalize_fields(field, field_friction, field_contact_distance, x, cfg.dx)
    c = lambda t: None if t is None else t.contiguous()  # noqa: E731
    collider_params, collider_data = _colliders.pack_colliders(colliders, x)
    # The parameters go as they are (often [N] expanded over the batch): the op makes them dense on its own
    # thread (csrc/step_host.h, dense_per_particle) where torch's copy would wake its OpenMP team.
    out = _results(step_op.step_forward(c(x), c(v), c(C), c(F), mass, volume, mu, lam, c(actuation),
                                        *_op_scalars(cfg), collider_params, collider_data,
                                        *_material_inputs(mats, x), eta, False, *_field_inputs(fields)), mats)
    if _check_finite:
        _finite_check(mats, *out)
    return out


def _field_inputs(fields) -> tuple:
    """The op's ``(field, field_friction, field_contact_distance)``; all None for the single-field step."""
    return (None, None, None) if fields is None else (fields.field, fields.friction, fields.distance)


def _op_scalars(cfg: validate.StepConfig) -> tuple:
    """The op's non-tensor arguments (``step_op.SCALAR_INPUTS``) from a validated config."""
    return cfg.dx, cfg.dt, list(cfg.grid_res), list(cfg.gravity), cfg.bound, cfg.friction, cfg.material_id


class PreparedStep:
    """:func:`mpm_step` with the scene and the per-particle parameters checked once, for a rollout.

    Built by :func:`prepare_step`. Each call ``step(x, v, C, F, actuation, colliders, Jp)`` runs
    the kernels directly on the state (``[B, N, dim]``, ``[B, N, dim, dim]``, contiguous,
    as the kernels return them), ``actuation`` (``[B, N, dim, dim]`` or None) and, when
    the step was prepared with a ``Jp``, snow's plastic volume ratio ``Jp`` ``[B, N]``
    (required then, refused otherwise): the kernels check their shapes, dtypes and
    devices themselves, so a bad call still raises, but only with the kernels' terser
    message. It returns ``(x, v, C, F)``, and the new ``Jp`` after them when prepared
    with one. Outputs and gradients are bitwise those of :func:`mpm_step` with the same
    arguments: the parameters (the plastic ones included) are broadcast to ``[B, N]``
    once where that leaves the autograd graph's arithmetic as it is (they need no
    gradient, or ``B = 1``, or they are ``[B, N]`` already), and every step otherwise,
    as :func:`mpm_step` does. Prepared with a ``field`` (multi-field contact), every
    step runs with those fields.
    """

    #: ``colliders`` may be a :class:`torchmpm.colliders.PackedColliders` (rows the caller packed).
    takes_packed_colliders = True

    def __init__(self, x: torch.Tensor, v: torch.Tensor, C: torch.Tensor, F: torch.Tensor, *, mass, volume, mu,
                 lam, material: Union[MaterialLike, torch.Tensor] = "neo_hookean", yield_stress=None,
                 friction_angle=None, theta_c=None, theta_s=None,
                 xi=None, Jp=None, viscosity=None, field=None, field_friction=None, field_contact_distance=None,
                 **scene) -> None:
        if not extension.available():
            extension.require("torchmpm.mpm_step")
        B, N, dim = validate.check_state(x, v, C, F)
        material, viscosity = split_viscosity(material, viscosity)
        self._material_args = dict(yield_stress=yield_stress, friction_angle=friction_angle, theta_c=theta_c,
                                   theta_s=theta_s, xi=xi)
        self._material = material
        self.materials: MaterialArgs = normalize_materials(material, x, validate.per_particle, Jp=Jp,
                                                           **self._material_args)
        self.config = validate.check_config(dim, B, N, material=self.materials.name, **scene)
        self._scalars = _op_scalars(self.config)
        # Per parameter: the [B, N] tensor the kernels get, or None to broadcast it every step
        # (a fresh broadcast per step, as mpm_step makes, keeps autograd's summation order).
        self._x = x
        self._per_particle = []
        for name, value in (("mass", mass), ("volume", volume), ("mu", mu), ("lam", lam)):
            full = validate.per_particle(name, value, x)
            once = B == 1 or not full.requires_grad or full is value
            self._per_particle.append((name, value, full.contiguous() if once else None))
        # The plastic parameters: stacked once unless one of them needs a gradient (then every
        # step, as mpm_step stacks them).
        plastic = self.materials.plastic(x)
        self._plastic = None if plastic is not None and plastic.requires_grad else (
            None if plastic is None else plastic.contiguous())
        self._restack = plastic is not None and plastic.requires_grad
        self.carries_Jp = self.materials.Jp is not None
        # The viscosity: [B, N] once (as the parameters above), or None with a fresh broadcast per step.
        self._viscosity_arg = viscosity
        eta = normalize_viscosity(viscosity, x, validate.per_particle)
        self.has_viscosity = eta is not None
        self._viscosity = None if eta is None or not (B == 1 or not eta.requires_grad or eta is viscosity) \
            else eta.contiguous()
        self._viscosity_per_step = eta is not None and self._viscosity is None
        # The fields: checked once; with a field_friction that needs a gradient its [K, K] matrix is made
        # anew every step (as mpm_step makes it), so that each step's graph reaches the argument.
        self._field_args = (field, field_friction, field_contact_distance)
        self._fields = normalize_fields(field, field_friction, field_contact_distance, x, self.config.dx)
        self._fields_per_step = self._fields is not None and self._fields.friction.requires_grad
        self.has_fields = self._fields is not None

    def open_loop_args(self) -> Optional[Tuple[List[torch.Tensor], tuple]]:
        """``([mass, volume, mu, lam] as [B, N], the op's scalars)`` for a fused rollout, or None.

        None unless every step would get the same tensors and nothing but the
        elastic step: no Jp, no plastic parameters, no material ids or F* (one
        elastic model), no viscosity or fields (the fused op takes neither), no parameter
        broadcast anew per step, ``set_check_finite`` off
        (torchmpm/simulator/open_loop.py).
        """
        params = [once for _, _, once in self._per_particle]
        if (any(p is None for p in params) or self.carries_Jp or self._plastic is not None or self._restack
                or self.materials.ids is not None or step_op.has_trial(self._scalars[-1]) or _check_finite
                or self.has_viscosity or self.has_fields):
            return None
        return params, self._scalars

    def __call__(self, x: torch.Tensor, v: torch.Tensor, C: torch.Tensor, F: torch.Tensor,
                 actuation: Optional[torch.Tensor] = None, colliders=None,
                 Jp: Optional[torch.Tensor] = None, impulses: bool = False) -> Tuple[torch.Tensor, ...]:
        """One step from ``(x, v, C, F)`` (and ``Jp``) with this step's ``colliders`` (as :func:`mpm_step`).

        Returns the new ``(x, v, C, F)``, or ``(x, v, C, F, Jp)`` when prepared with a Jp; with
        ``impulses``, followed by the impulse each collider received from the grid in this step,
        ``[B, K, 8]`` (J at ``[0, dim)``, L about the collider's ``t`` at 3 (2D) or ``[3, 6)`` (3D), the
        touched nodes' mass at 6; differentiable, docs/physics.md "Free rigid bodies").
        """
        if (Jp is None) == self.carries_Jp:
            raise ValueError("Jp is required: this step was prepared with a Jp (snow's state)" if self.carries_Jp
                             else "Jp given, but this step was prepared without one (prepare_step(..., Jp=...))")
        params = [once if once is not None else validate.per_particle(name, value, self._x)
                  for name, value, once in self._per_particle]
        mats = self.materials
        plastic = self._plastic
        if self._restack:
            mats = normalize_materials(self._material, self._x, validate.per_particle, Jp=Jp, **self._material_args)
            plastic = mats.plastic(x)
        if Jp is not None:
            Jp = validate.per_particle("Jp", Jp, x)
        eta = self._viscosity
        if self._viscosity_per_step:
            eta = normalize_viscosity(self._viscosity_arg, self._x, validate.per_particle)
        fields = self._fields
        if self._fields_per_step:
            fields = normalize_fields(*self._field_args, self._x, self.config.dx)
        collider_params, collider_data = _colliders.pack_colliders(colliders, x)
        if impulses and collider_params is None:
            raise ValueError("impulses=True needs colliders: the impulses are those the colliders receive")
        raw = step_op.step_forward(x, v, C, F, *params, actuation, *self._scalars, collider_params,
                                   collider_data, mats.ids, plastic, Jp, eta, impulses, *_field_inputs(fields))
        out = _results(raw, mats)
        if _check_finite:
            _finite_check(mats, *out)
        return out + (raw[6],) if impulses else out


def prepare_step(x: torch.Tensor, v: torch.Tensor, C: torch.Tensor, F: torch.Tensor, *,
                 mass: Union[torch.Tensor, float], volume: Union[torch.Tensor, float],
                 mu: Union[torch.Tensor, float], lam: Union[torch.Tensor, float], dx: float, dt: float,
                 grid_res: Union[int, Sequence[int]], gravity: Sequence[float], bound: int = 3,
                 friction: float = 0.0, material: Union[MaterialLike, torch.Tensor] = "neo_hookean",
                 yield_stress: Union[torch.Tensor, float, None] = None,
                 friction_angle: Union[torch.Tensor, float, None] = None,
                 theta_c: Union[torch.Tensor, float, None] = None, theta_s: Union[torch.Tensor, float, None] = None,
                 xi: Union[torch.Tensor, float, None] = None, Jp: Optional[torch.Tensor] = None,
                 viscosity: Union[torch.Tensor, float, None] = None, field: Optional[torch.Tensor] = None,
                 field_friction: Union[torch.Tensor, float, None] = None,
                 field_contact_distance: Optional[float] = None) -> PreparedStep:
    """Check :func:`mpm_step`'s arguments once, for a rollout from ``(x, v, C, F)`` (and ``Jp``); returns its step.

    Args:
        x, v, C, F: the rollout's initial state (fixes ``B``, ``N``, dim, dtype, device).
        mass, volume, mu, lam, dx, dt, grid_res, gravity, bound, friction, material,
        yield_stress, friction_angle, theta_c, theta_s, xi, viscosity: as :func:`mpm_step`.
        field, field_friction, field_contact_distance: multi-field contact, as :func:`mpm_step`
            (every step of the rollout keeps each particle's field).
        Jp: the initial plastic volume ratio ``[N]`` or ``[B, N]`` (as :func:`mpm_step`;
            required where snow is used); given, every step takes and returns one.
    Returns:
        A :class:`PreparedStep`: ``step(x, v, C, F, actuation=None, colliders=None) -> (x, v, C, F)``,
        or with a Jp ``step(x, v, C, F, actuation, colliders, Jp=Jp) -> (x, v, C, F, Jp)``.
    Raises:
        ValueError, TypeError: as :func:`mpm_step`, for these arguments.
    """
    return PreparedStep(x, v, C, F, mass=mass, volume=volume, mu=mu, lam=lam, dx=dx, dt=dt, grid_res=grid_res,
                        gravity=gravity, bound=bound, friction=friction, material=material,
                        yield_stress=yield_stress, friction_angle=friction_angle, theta_c=theta_c, theta_s=theta_s,
                        xi=xi, Jp=Jp, viscosity=viscosity, field=field, field_friction=field_friction,
                        field_contact_distance=field_contact_distance)
