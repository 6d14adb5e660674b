"""``Simulator``: a scene (grid, time step, walls, material) plus a body's particles, as an ``nn.Module``.

It composes the pieces of this package and of the library:

- :class:`~torchmpm.simulator.quantities.ParticleQuantities` (its base class):
  the stored per-particle quantities, any of which can be an ``nn.Parameter``;
- :mod:`torchmpm.actuation`: activations ``[B, n_actuators]`` from a controller
  become the material-space stress ``strength * sum_k a_k * basis_k`` of each particle;
- :mod:`torchmpm.physics` and :mod:`torchmpm.domain`: the stability check and the
  valid particle box, run at construction and at the start of each rollout;
- :func:`torchmpm.simulator.rollout.rollout`: the controller loop, recording and
  gradient checkpointing.

What it adds itself: the scene's scalar step arguments, the observation of
:mod:`torchmpm.observations`, and pinned particles (``fixed``, e.g. a clamped
base): after every step they are put back at their rest position with zero
velocity, zero affine velocity and ``F = I``, and they enter the step much
heavier than they are, so the grid nodes they touch stay at rest.
"""
from __future__ import annotations

import math
import warnings
from typing import Callable, Dict, Iterable, Optional, Sequence, Tuple, Union

import torch
from torch import nn

from ..ops import actuation_op
from .. import actuation as act
from ..bodies import RigidBodies, coupled_step
from ..materials import MaterialLike
from ..materials import per_particle as pm
from ..domain import check_inside_box
from ..observations import body_observation, body_observation_dim, group_observation, group_weights, observation_dim
from ..physics import DEFAULT_CFL_LIMIT, check_stability, rest_state, wave_speed
from ..progress import ProgressBar
from .quantities import PLASTIC_QUANTITIES, Bounds, ParticleQuantities, TensorLike, check_positions
from .open_loop import fused_rollout
from .scene import LEGACY_KEYWORDS, Grid, Walls, legacy_keywords
from .rollout import Controller, check_rollout_args, needs_observation, open_loop_table, rollout
from .state import RolloutResult, State, as_state

__all__ = ["Simulator", "StepFn", "default_step_fn"]

StepFn = Callable[..., Tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]]


def default_step_fn() -> StepFn:
    """``torchmpm.mpm_step``, the compiled kernels.

    Raises:
        ExtensionError: they are not built (or stale), saying how to build them
            and that ``step_fn=torchmpm.reference.mpm_step`` runs without them.
    """
    from ..ops import extension
    from ..step import mpm_step  # at call time: torchmpm imports this module

    if not extension.available():
        extension.require("Simulator (step_fn=None: torchmpm.mpm_step)")
    return mpm_step


def _float64(name: str, value: TensorLike, n: int) -> torch.Tensor:
    """A number or ``[n]`` values as a float64 CPU tensor ``[n]`` (NaN allowed: the caller checks)."""
    t = torch.as_tensor(value.detach() if isinstance(value, torch.Tensor) else value,
                        dtype=torch.float64).cpu()
    if t.dim() == 0:
        return t.expand(n).clone()
    if tuple(t.shape) != (n,):
        raise ValueError(f"{name} must be a number or have shape [{n}] (one value per particle), got "
                         f"{list(t.shape)}")
    return t.clone()


def _plastic_values(material_id: torch.Tensor, given: Dict[str, Optional[TensorLike]]):
    """The plastic parameters the particles' models read, checked and with non-readers filled.

    Returns:
        ``(values, readers)``: ``name -> [N]`` float64 and ``name -> [N]`` bool, for
        each parameter some particle reads (snow's defaulted when not given).
    """
    N = material_id.shape[0]
    defaults = pm.plastic_defaults(N)
    values, readers = {}, {}
    for name in pm.read_by(material_id):
        t = defaults[name] if given[name] is None else _float64(name, given[name], N)
        pm.check_plastic(name, t, material_id)
        values[name] = pm.fill_unread(name, t, material_id)
        readers[name] = material_id == pm.MATERIAL_IDS[pm.reader(name)]
    return values, readers


#: Particles per cell per axis above which a robot looks built for a finer grid than the simulator's.
DENSE_PARTICLES_PER_CELL = 3.0


def _warn_if_built_for_another_grid(robot, dx: float) -> None:
    """Warn when the robot's particle spacing says it was built for a much finer grid than ``dx``
    (a builder left at its default ``dx``): many times the particles, and the cost, for nothing."""
    volume = torch.as_tensor(robot.particle_volume, dtype=torch.float64)
    spacing = float(volume.median()) ** (1.0 / int(robot.dim))
    per_cell = dx / spacing
    if per_cell > DENSE_PARTICLES_PER_CELL:
        warnings.warn(f"the robot has about {per_cell:.1f} particles per cell per axis of this grid (dx={dx:.4g}); "
                      f"the builders make 2 at the dx they are given, so it was probably built for "
                      f"dx={spacing * 2:.4g}: its {int(robot.positions.shape[0])} particles are about "
                      f"{(per_cell / 2) ** int(robot.dim):.0f}x what this grid needs. Pass dx={dx:.4g} to the "
                      f"builders (shapes, beds, from_mesh, from_image)", UserWarning, stacklevel=3)


def _robot_material(robot, material, plastic: Dict[str, TensorLike]) -> pm.MaterialField:
    """The material field of a simulator built from ``robot``, with ``material`` (and the deprecated
    plastic keywords) replacing the robot's where given."""
    n = int(robot.positions.shape[0])
    if material is None and not plastic:
        return robot.material_field
    own = dict(plastic)
    if material is not None and pm.is_one_material(material):
        own.update(pm.as_material(material).given())
    keep = {k: getattr(robot, k) for k in PLASTIC_QUANTITIES if k not in own}
    return pm.MaterialField.of(robot.material_id if material is None else material, n,
                               Jp=plastic.get("Jp", robot.Jp), **keep, **{k: v for k, v in plastic.items() if k != "Jp"})


class _KeptStepKwargs:
    """Simulator.step_kwargs' last result, valid while its sources and it are unmodified."""

    def __init__(self, sources: Tuple[torch.Tensor, ...], kwargs: Dict[str, torch.Tensor]) -> None:
        self.sources = sources
        self.kwargs = dict(kwargs)
        self._versions = tuple(t._version for t in (*sources, *self.kwargs.values()))
        self._wave_speed: Optional[torch.Tensor] = None

    def still_valid(self, sources: Tuple[torch.Tensor, ...]) -> bool:
        # The same tensors, none modified in place since (a caller may have modified a result, too).
        return (len(sources) == len(self.sources) and all(a is b for a, b in zip(sources, self.sources))
                and tuple(t._version for t in (*self.sources, *self.kwargs.values())) == self._versions)

    def holds(self, params: Dict[str, torch.Tensor]) -> bool:
        return params.keys() == self.kwargs.keys() and all(params[k] is t for k, t in self.kwargs.items())

    def wave_speed(self) -> torch.Tensor:
        if self._wave_speed is None:
            with torch.no_grad():
                self._wave_speed = wave_speed(**{k: t.detach() for k, t in self.kwargs.items()})
        return self._wave_speed


class Simulator(ParticleQuantities):
    """A scene and a robot's particles; rolls out MLS-MPM with a controller.

    Args:
        positions: ``[N, dim]`` initial particle positions.
        dt: time step.
        grid: the background grid, :class:`~torchmpm.simulator.scene.Grid` ``(dx, res)``.
        material: the material of every particle: a material value for all
            (``Sand(friction_angle=30)``, :mod:`torchmpm.materials`), a model name
            (``"sand:friction_angle=30"``) or id, ``[N]`` names or ids (models whose
            parameters have defaults only), or a
            :class:`~torchmpm.materials.per_particle.MaterialField` with per-particle
            parameters and snow's initial ``Jp`` (``Robot.material_field``: a robot on a
            sand bed, in a water tank). The plastic parameters are stored (and passed to
            the step) only when some particle reads them; particles that do not read one
            get the readers' mean (:func:`torchmpm.materials.per_particle.fill_unread`).
            With a snow particle, :class:`State` carries ``Jp [B, N]`` from step to step
            (checkpointed rollouts included); without, ``State.Jp`` is None.
        walls: :class:`~torchmpm.simulator.scene.Walls` ``(bound, friction)``: wall
            thickness in cells and friction coefficient (``0`` frictionless,
            ``float('inf')`` sticky); default ``Walls()`` (3 cells, frictionless).
        gravity: ``dim`` floats, or one float applied on axis 1 (vertical);
            default ``-9.8`` on axis 1.
        viscosity: a Kelvin-Voigt viscosity ``eta_p >= 0`` (Pa s), a number or ``[N]``, for
            every model (docs/physics.md; :func:`torchmpm.mpm_step`); default None: none.
            Learnable with ``make_parameter("viscosity")``; the stability check adds its
            term ``4 dim dt eta / (rho dx^2)``.
        volume: per-particle initial volume ``[N]`` or a number; default
            ``(dx/2)^dim`` (2^dim particles per cell, as in docs/benchmarks.md (scenes)).
        E, nu: Young's modulus and Poisson ratio (``[N]`` or numbers); Lamé
            parameters are derived from them. Alternatively give
        mu, lam: Lamé parameters directly (DiffTaichi's ``mu = lam = E``); then
            ``E``/``nu`` must be None.
        density: ``[N]`` or a number, mass = density * volume. Alternatively give
        mass: ``[N]`` or a number directly (then ``density`` must be None).
        velocity: initial velocity ``[N, dim]`` or ``[dim]``; default zero.
        group: ``[N]`` long actuator group per particle (``-1`` passive); default all passive.
        n_groups: number of groups (default ``group.max() + 1``).
        fibers: ``[n_groups, dim]`` (or ``[dim]``) uniaxial fibre direction per group,
            one activation channel per group. Alternatively give the general form
        actuation_basis, actuation_channel, n_actuators: ``basis [N, m, dim, dim]``
            and ``channel [N, m]`` (long, ``-1`` unused): particle ``p``'s actuation
            stress is ``strength * sum_k a[channel[p, k]] * basis[p, k]``.
        strength: actuation strength (>= 0) multiplying every activation.
        fixed: optional ``[N]`` bool, particles pinned in place: after every step their
            ``x`` is reset to their (current) rest position, ``v`` and ``C`` to zero and
            ``F`` to the identity, and the step sees them ``FIXED_MASS_SCALE`` (1e4) times
            heavier, so the grid nodes they share with the free particles stay at rest:
            a clamp, the way a base holds a finger or an arm. Default: none
            (``Simulator.from_robot`` uses ``robot.fixed``).
        parameters: names to make ``nn.Parameter`` right away (see :meth:`make_parameter`).
        E_bounds, nu_bounds, density_bounds: optional ``(lo, hi)`` clamps applied in
            the forward pass (``lo``/``hi`` may be None); E and density are positive
            anyway through their log parametrisation. ``nu_bounds`` defaults to
            ``(-0.999, 0.499)`` so that ``lam`` stays finite.
        cfl_limit: refuse (ValueError) a ``dt`` for which the elastic wave speed
            ``sqrt((lam + 2 mu) / rho)`` plus the initial particle speed crosses more
            than this many cells per step (:func:`torchmpm.physics.check_stability`; with a
            viscosity, the combined number with its term), checked here and at the start
            of every rollout; None disables the check.
        step_fn: the step function, ``torchmpm.mpm_step`` by default; tests pass
            ``torchmpm.reference.mpm_step``.
        colliders: rigid colliders (:mod:`torchmpm.colliders`) for every step: a Collider or a
            list (static), a function ``t -> Collider or list`` (scripted), or a schedule such
            as :class:`torchmpm.colliders.motion.LearnableTrajectory` (an ``nn.Module``, whose
            parameters then belong to the simulator); see
            :func:`torchmpm.colliders.motion.as_schedule`.
        bodies: free rigid bodies (:class:`torchmpm.bodies.RigidBodies`), two-way coupled to the
            particles: every step is :func:`torchmpm.bodies.coupled_step` (the bodies enter it as
            colliders after ``colliders``, take the grid's impulse, gravity and their contacts with
            the walls, the colliders and each other). Their state travels in :class:`State`
            (``state.bodies``, set by :meth:`initial_state`; checkpointed rollouts carry it); the
            observation adds each body's pose and velocity. A mass that is an ``nn.Parameter``
            becomes a parameter of the simulator (``body_mass_<k>``).
        field: ``[N]`` integer contact field (body) per particle, for multi-field contact
            (docs/physics.md, "Multi-field contact"; :func:`torchmpm.mpm_step`): particles of
            different fields each get a grid velocity field and meet through a Coulomb contact
            at the nodes they share, so they slip and separate instead of moving as one
            (``Robot.combine(walker, bed, separate_fields=True)``; ``from_robot`` uses
            ``robot.field``). None or one field: the single-field step, bitwise.
        field_friction: the pairs' friction coefficients ``>= 0`` (``inf``: sticky): a number,
            a 0-dim or a symmetric ``[K, K]`` tensor (an ``nn.Parameter`` becomes the simulator's
            parameter ``field_friction_param``, used as it is), or None (frictionless). Learnable in its log with
            ``make_parameter("field_friction")``.
        field_contact_distance: the gap criterion's distance (default ``dx``; ``inf``: none).
        dtype, device: of the stored tensors (default: torch's default dtype).
    """

    #: Mass multiplier of pinned particles in the step (see ``fixed``).
    FIXED_MASS_SCALE = 1e4

    def __init__(self, positions: torch.Tensor, *, dt: float, grid: Optional[Grid] = None,
                 material: Union[MaterialLike, pm.MaterialField, Sequence, torch.Tensor] = "neo_hookean",
                 walls: Optional[Walls] = None, gravity: Optional[Union[float, Sequence[float]]] = None,
                 viscosity: Optional[TensorLike] = None, volume: Optional[TensorLike] = None,
                 E: Optional[TensorLike] = None, nu: Optional[TensorLike] = None,
                 mu: Optional[TensorLike] = None, lam: Optional[TensorLike] = None,
                 density: Optional[TensorLike] = None, mass: Optional[TensorLike] = None,
                 velocity: Optional[TensorLike] = None,
                 group: Optional[torch.Tensor] = None, n_groups: Optional[int] = None,
                 fibers: Optional[TensorLike] = None,
                 actuation_basis: Optional[torch.Tensor] = None, actuation_channel: Optional[torch.Tensor] = None,
                 n_actuators: Optional[int] = None, strength: float = 1.0,
                 fixed: Optional[TensorLike] = None,
                 parameters: Iterable[str] = (),
                 E_bounds: Bounds = None, nu_bounds: Bounds = (-0.999, 0.499), density_bounds: Bounds = None,
                 cfl_limit: Optional[float] = DEFAULT_CFL_LIMIT, step_fn: Optional[StepFn] = None,
                 colliders=None, bodies: Optional[RigidBodies] = None,
                 field: Optional[TensorLike] = None, field_friction: Optional[TensorLike] = None,
                 field_contact_distance: Optional[float] = None,
                 dtype: Optional[torch.dtype] = None, device: Optional[Union[str, torch.device]] = None,
                 **deprecated) -> None:
        # **deprecated: dx, grid_res, bound, friction and the plastic keywords (scene.LEGACY_KEYWORDS),
        # accepted for one release with a DeprecationWarning.
        from ..ops import validate  # the kernel and the reference share these checks

        grid, walls, legacy = legacy_keywords("Simulator", deprecated, grid, walls)
        material, viscosity = pm.split_viscosity(material, viscosity)  # a material value's own viscosity
        positions = check_positions(positions)
        N, dim = positions.shape
        if isinstance(grid.res, int):
            res = (grid.res,) * dim
        else:
            res = tuple(int(r) for r in grid.res)
            if len(res) != dim:
                raise ValueError(f"the robot is {dim}D but the grid's res has {len(res)} axes ({tuple(grid.res)}); "
                                 f"give an int or {dim} ints")
        if gravity is None:
            gravity = -9.8
        if isinstance(gravity, (int, float)):
            grav = [0.0] * dim
            grav[1] = float(gravity)
            gravity = grav
        gravity = [float(g) for g in gravity]
        if len(gravity) != dim:
            raise ValueError(f"the robot is {dim}D but gravity has {len(gravity)} components ({gravity})")
        if isinstance(material, pm.MaterialField):
            if legacy:
                raise TypeError(f"Simulator: material is a MaterialField, which holds the particles' parameters; "
                                f"{', '.join(sorted(legacy))} cannot be given beside it")
            if len(material) != N:
                raise ValueError(f"material is a MaterialField of {len(material)} particles, but positions has {N}")
            mfield = material
        else:
            mfield = pm.MaterialField.of(material, N, **legacy)
        material_id = mfield.ids
        spec = pm.material_spec(material_id)
        cfg = validate.check_config(dim, 1, N, dx=grid.dx, dt=dt, grid_res=res, gravity=gravity, bound=walls.bound,
                                     friction=walls.friction, material=spec if isinstance(spec, str) else None)
        plastic, readers = _plastic_values(material_id, mfield.params)
        jp0 = mfield.Jp if "snow" in pm.present_models(material_id) else None
        if not (isinstance(strength, (int, float)) and math.isfinite(strength) and strength >= 0):
            raise ValueError(f"strength must be a finite number >= 0, got {strength!r}")
        if cfl_limit is not None and not (isinstance(cfl_limit, (int, float)) and 0 < cfl_limit < math.inf):
            raise ValueError(f"cfl_limit must be a finite number > 0 or None, got {cfl_limit!r}")
        step_fn = step_fn if step_fn is not None else default_step_fn()
        super().__init__(positions, volume=(0.5 * cfg.dx) ** dim if volume is None else volume, E=E, nu=nu,
                         mu=mu, lam=lam, density=density, mass=mass, velocity=velocity, E_bounds=E_bounds,
                         nu_bounds=nu_bounds, density_bounds=density_bounds, plastic=plastic, readers=readers,
                         Jp=jp0, viscosity=viscosity, dtype=dtype, device=device)
        dtype = dtype or torch.get_default_dtype()
        self.dx, self.dt, self.grid_res, self.gravity = cfg.dx, cfg.dt, cfg.grid_res, cfg.gravity
        self.bound, self.friction = cfg.bound, cfg.friction
        self.register_buffer("material_id", material_id.to(device))
        #: Names of the models of the particles, in id order.
        self.materials = pm.present_models(material_id)
        self._uniform_material = spec if isinstance(spec, str) else None
        self.strength = float(strength)
        self.cfl_limit = cfl_limit
        self._kept_step_kwargs = None  # step_kwargs' last result and its sources, while they need no gradient
        self.step_fn = step_fn
        from ..colliders.motion import as_schedule
        self.colliders = as_schedule(colliders)
        if bodies is not None:
            if not isinstance(bodies, RigidBodies):
                raise TypeError(f"bodies must be a torchmpm.bodies.RigidBodies, got {type(bodies).__name__}")
            if bodies.dim != dim:
                raise ValueError(f"bodies are {bodies.dim}D but the particles are {dim}D")
            for k, b in enumerate(bodies.bodies):
                if isinstance(b.mass, torch.nn.Parameter):  # learnable: the simulator's optimiser sees it
                    self.register_parameter(f"body_mass_{k}", b.mass)
        #: The free rigid bodies (:class:`torchmpm.bodies.RigidBodies`), or None.
        self.bodies = bodies

        if group is None:
            group = torch.full((N,), -1, dtype=torch.long)
        group = torch.as_tensor(group, device=device).long()
        if group.shape != (N,):
            raise ValueError(f"group must have shape [{N}] (one entry per particle), got {list(group.shape)}")
        if n_groups is None:
            n_groups = int(group.max()) + 1 if bool((group >= 0).any()) else 0
        if int(group.min()) < -1 or int(group.max()) > n_groups - 1:
            raise ValueError(f"group entries must lie in [-1, n_groups - 1] = [-1, {n_groups - 1}]")
        self.n_groups = int(n_groups)
        self.register_buffer("group", group)
        channel, basis, self.n_actuators = act.particle_actuation(
            N, dim, group, fibers=fibers, basis=actuation_basis, channel=actuation_channel,
            n_actuators=n_actuators, dtype=dtype, device=device)
        self.register_buffer("act_channel", act.pad_channels(channel, self.n_actuators))
        self.register_buffer("act_basis", basis.clone())

        if fixed is None:
            fixed_mask = torch.zeros(N, dtype=torch.bool, device=device)
        else:
            fixed_mask = torch.as_tensor(fixed, device=device)
            if fixed_mask.dim() == 0:
                fixed_mask = fixed_mask.expand(N)
            if fixed_mask.shape != (N,):
                raise ValueError(f"fixed must be a bool or have shape [{N}] (one entry per particle), "
                                 f"got {list(fixed_mask.shape)}")
            fixed_mask = fixed_mask.bool().clone()
        self.register_buffer("fixed", fixed_mask)
        self.n_fixed = int(fixed_mask.sum())
        self._init_fields(field, field_friction, field_contact_distance, dtype, device)

        for name in parameters:
            self.make_parameter(name)
        self.check_grid(self.positions.detach())
        self.check_stability()

    # ------------------------------------------------------------------ construction

    @classmethod
    def from_robot(cls, robot, *, dt: float, grid: Optional[Grid] = None, walls: Optional[Walls] = None,
                   gravity: Optional[Union[float, Sequence[float]]] = None,
                   material: Union[None, MaterialLike, pm.MaterialField, Sequence, torch.Tensor] = None,
                   strength: float = 1.0,
                   E: Optional[TensorLike] = None, nu: Optional[TensorLike] = None,
                   mu: Optional[TensorLike] = None, lam: Optional[TensorLike] = None,
                   density: Optional[TensorLike] = None, mass: Optional[TensorLike] = None,
                   volume: Optional[TensorLike] = None, velocity: Optional[TensorLike] = None,
                   dtype: Optional[torch.dtype] = None, device: Optional[Union[str, torch.device]] = None,
                   **kwargs) -> "Simulator":
        """Build a simulator from a :class:`torchmpm.robot.Robot`.

        The robot's ``positions``, ``E``, ``nu``, ``density``, ``particle_volume``,
        material (its ``material_field``: model ids, plastic parameters, initial
        ``Jp``), ``group``, ``fixed``, contact ``field`` (when it has two or more) and
        actuation model are used unless
        overridden: pass ``mu``/``lam`` to give Lamé parameters directly (then the
        robot's E/nu are ignored), ``mass`` to give masses directly (then its density
        is ignored), ``volume``, ``material`` (a material value for all particles, whose
        own parameters replace the robot's; the robot's fill the others), ``fixed``.
        ``grid``, ``walls``: as the constructor. Other keyword arguments go to the
        constructor (``parameters``, ``E_bounds``, ``cfl_limit``, ``step_fn``, ...).

        The actuation stress is taken from ``robot.actuation_stress`` by probing it
        with each unit activation (:func:`torchmpm.actuation.probe_actuation`), so the
        simulator reproduces it exactly (it must be linear in the activation and in
        ``strength``, as docs/physics.md's models are).

        The particles must lie in the grid's valid box
        (:func:`torchmpm.domain.check_inside_box`, the rule of the step);
        :meth:`torchmpm.robot.Robot.check_inside` states the same rule with walls.
        """
        rdim = int(robot.dim)
        positions = torch.as_tensor(robot.positions)
        if positions.shape[-1] != rdim:
            raise ValueError(f"robot.dim is {rdim} but its positions have shape {list(positions.shape)}")
        if mu is None and lam is None:
            E = robot.E if E is None else E
            nu = robot.nu if nu is None else nu
        if mass is None:
            density = robot.density if density is None else density
        volume = robot.particle_volume if volume is None else volume
        legacy = {k: kwargs.pop(k) for k in list(kwargs) if k in LEGACY_KEYWORDS}
        grid, walls, plastic = legacy_keywords("Simulator.from_robot", legacy, grid, walls)
        material, viscosity = pm.split_viscosity(material, kwargs.pop("viscosity", None))
        if viscosity is not None:
            kwargs["viscosity"] = viscosity
        _warn_if_built_for_another_grid(robot, grid.dx)
        material = _robot_material(robot, material, plastic)
        channel, basis, n_act = act.probe_actuation(robot, torch.float64)
        if getattr(robot, "placement_hint", None) and grid is not None:  # check_grid's rule, the robot's advice
            robot.check_inside(grid.dx, grid.res, bound=None)
        kwargs.setdefault("fixed", getattr(robot, "fixed", None))
        if getattr(robot, "n_fields", 1) > 1:  # its parts meet through multi-field contact
            kwargs.setdefault("field", robot.field)
        if getattr(robot, "viscosity", None) is not None:
            kwargs.setdefault("viscosity", robot.viscosity)
        return cls(positions, grid=grid, walls=walls, dt=dt, gravity=gravity,
                   material=material, volume=volume, E=E, nu=nu, mu=mu, lam=lam, density=density, mass=mass,
                   velocity=velocity, group=robot.group, n_groups=int(robot.n_groups),
                   actuation_basis=basis, actuation_channel=channel, n_actuators=n_act,
                   strength=strength, dtype=dtype, device=device, **kwargs)

    # ------------------------------------------------------------------ step arguments

    def step_kwargs(self) -> Dict[str, torch.Tensor]:
        """The per-particle step arguments ``dict(mass, volume, mu, lam)``, each ``[N]``, differentiable.

        Pinned (``fixed``) particles enter the step with their mass multiplied by
        :attr:`FIXED_MASS_SCALE`, so the grid nodes they touch stay (nearly) at rest.
        While none of the stored quantities they derive from needs a gradient and
        none has changed (the same tensors, not modified in place), a call returns
        the last call's tensors instead of deriving them again.
        """
        # Why keep them: a rollout derives them once, with exp/sqrt-style ATen operations on
        # [N] tensors that run on torch's OpenMP team from about 2,048 particles; under other
        # processes' load each such operation can wait for a descheduled team thread,
        # which made a 2-thread walker rollout 2-3x slower than a 1-thread one.
        sources = (*self.particle_kwargs_sources(), self.fixed)
        kept = getattr(self, "_kept_step_kwargs", None)  # absent in a Simulator pickled before it existed
        if kept is not None and kept.still_valid(sources):
            return dict(kept.kwargs)
        kw = self.particle_kwargs()
        if self.n_fixed:
            kw["mass"] = torch.where(self.fixed, kw["mass"] * self.FIXED_MASS_SCALE, kw["mass"])
        # Not kept where a gradient needs this call's graph, nor inference tensors (no version counter).
        keep = not any(t.requires_grad or t.is_inference() for t in (*sources, *kw.values()))
        self._kept_step_kwargs = _KeptStepKwargs(sources, kw) if keep else None
        return kw

    def _kept_wave_speed(self, params: Dict[str, torch.Tensor]) -> Optional[torch.Tensor]:
        # The wave speed of params where they are the kept step_kwargs (computed on first use), else None.
        kept = getattr(self, "_kept_step_kwargs", None)
        return kept.wave_speed() if kept is not None and kept.holds(params) else None

    def _init_fields(self, field, friction, distance, dtype: torch.dtype, device) -> None:
        # The contact fields, checked here once by the step's own rules (ops.field_args).
        from ..ops.field_args import check_contact_distance, check_fields

        self.n_fields = 1
        self.field_contact_distance = distance
        self._field_friction = None
        if field is None:
            if friction is not None or distance is not None:
                raise ValueError("field_friction and field_contact_distance need field (a contact field index per "
                                 "particle; Robot.combine(..., separate_fields=True) makes one per part)")
            self.register_buffer("field", None)
            return
        field = torch.as_tensor(field, device=device)
        if isinstance(friction, torch.Tensor) and not isinstance(friction, nn.Parameter):
            friction = friction.to(dtype=dtype, device=device)
        x = self.positions.detach().to(dtype).unsqueeze(0)
        field, K, _ = check_fields(field, friction, x)
        check_contact_distance(distance, self.dx)
        self.register_buffer("field", field[0].clone())
        self.n_fields = K
        if isinstance(friction, nn.Parameter):  # the optimiser of the simulator sees it
            self.register_parameter("field_friction_param", friction)
        else:
            self._field_friction = friction

    @property
    def field_friction(self) -> Union[torch.Tensor, float, None]:
        """The pairs' friction coefficients the step gets (a number, a tensor or None; see ``field_friction=``)."""
        raw = getattr(self, "raw_field_friction", None)
        if raw is not None:
            return torch.exp(raw)
        param = getattr(self, "field_friction_param", None)
        return param if param is not None else self._field_friction

    def field_kwargs(self) -> Dict[str, object]:
        """The step's multi-field arguments ``dict(field, field_friction, field_contact_distance)``.

        ``field`` is ``[N]`` int64; empty with one field (the single-field step).
        """
        if self.n_fields < 2:
            return {}
        return {"field": self.field, "field_friction": self.field_friction,
                "field_contact_distance": self.field_contact_distance}

    def make_parameter(self, name: str, *, shared: bool = False, bounds: Bounds = None) -> nn.Parameter:
        """As :meth:`ParticleQuantities.make_parameter`; also ``"field_friction"``.

        ``"field_friction"`` (a scene with two or more contact fields and finite coefficients
        ``> 0``) becomes ``raw_field_friction``, the logarithm of the coefficient (0-dim for a
        number, ``[K, K]`` for a matrix), so it stays positive under any update.
        """
        if name != "field_friction":
            return super().make_parameter(name, shared=shared, bounds=bounds)
        if self.n_fields < 2:
            raise ValueError("make_parameter('field_friction'): this scene has one contact field; give field= "
                             "(a field index per particle) with two or more fields")
        if shared or bounds is not None:
            raise ValueError("make_parameter('field_friction') takes neither shared nor bounds: the coefficient "
                             "is learned in its log (positive under any update)")
        value = self.field_friction
        dtype = self.positions.dtype if not isinstance(value, torch.Tensor) else value.dtype
        t = torch.as_tensor(0.0 if value is None else value, dtype=dtype, device=self.positions.device).detach()
        off = ~torch.eye(self.n_fields, dtype=torch.bool, device=t.device) if t.dim() == 2 else None
        check = t[off] if off is not None else t
        if not bool(torch.isfinite(check).all()) or not bool((check > 0).all()):
            raise ValueError(f"make_parameter('field_friction'): the coefficients must be finite and > 0 to be "
                             f"learned in their log, got {t.tolist()}")
        if off is not None:  # the diagonal is unused: any finite value keeps the log finite
            t = torch.where(off, t, torch.ones_like(t))
        if hasattr(self, "field_friction_param"):
            del self.field_friction_param
        self._field_friction = None
        param = nn.Parameter(torch.log(t).clone())
        self.register_parameter("raw_field_friction", param)
        return param

    @property
    def material(self) -> pm.MaterialSpec:
        """``material=`` of the step: the name when all particles share a model, else the ``[N]`` ids buffer."""
        return self._uniform_material if self._uniform_material is not None else self.material_id

    @property
    def has_snow(self) -> bool:
        """Whether a particle is snow: then :class:`State` carries ``Jp``."""
        return "snow" in self.materials

    def scene_kwargs(self) -> Dict[str, object]:
        """The scene's step arguments ``dict(dx, dt, grid_res, gravity, bound, friction, material)``.

        ``material`` is :attr:`material` (a name, or the ``[N]`` ids of a mixed scene).
        """
        return {"dx": self.dx, "dt": self.dt, "grid_res": self.grid_res, "gravity": self.gravity,
                "bound": self.bound, "friction": self.friction, "material": self.material}

    # ------------------------------------------------------------------ checks

    def check_grid(self, x: torch.Tensor) -> None:
        """Raise ValueError if a particle of ``x`` (``[N, dim]`` or ``[B, N, dim]``) is outside the valid box.

        The rule and its message: :func:`torchmpm.domain.check_inside_box`.
        """
        check_inside_box(x, self.dx, self.grid_res,
                         hint="enlarge grid_res, change dx, or move the robot (Robot.translate / Robot.scale)")

    def check_stability(self, params: Optional[Dict[str, torch.Tensor]] = None,
                        velocity: Optional[torch.Tensor] = None) -> None:
        """Raise ValueError if ``dt`` violates the CFL condition (:func:`torchmpm.physics.check_stability`).

        Args:
            params: the step arguments (default :meth:`step_kwargs`).
            velocity: particle velocities (default: the stored initial velocity).
        """
        if self.cfl_limit is None:
            return
        p = params if params is not None else self.step_kwargs()
        viscous = self.viscosity_kwargs()
        if viscous:
            viscous["dim"] = self.dim
        check_stability(dt=self.dt, dx=self.dx, **p, velocity=self.velocity if velocity is None else velocity,
                        cfl_limit=self.cfl_limit, particle_wave_speed=self._kept_wave_speed(p), **viscous)

    # ------------------------------------------------------------------ state and observation

    def initial_state(self, batch_size: int = 1, velocity: Optional[torch.Tensor] = None) -> State:
        """The rest state (:func:`torchmpm.physics.rest_state`): ``x`` = positions, ``v``, ``C = 0``, ``F = I``.

        Args:
            batch_size: ``B``.
            velocity: optional override, ``[dim]``, ``[N, dim]`` or ``[B, N, dim]``
                (default: the stored initial velocity).
        Returns:
            :class:`State` with ``x, v [B, N, dim]``, ``C, F [B, N, dim, dim]``, with a
            snow particle ``Jp [B, N]`` (the stored initial ``Jp``; else None), and with free
            bodies their initial :class:`~torchmpm.bodies.BodyState` (their shapes' poses and
            velocities, :meth:`torchmpm.bodies.RigidBodies.initial_state`; else None);
            differentiable in the positions/velocity/Jp parameters and the bodies' initial poses.
        """
        x, v, C, F = rest_state(self.positions, batch_size, self.velocity if velocity is None else velocity)
        Jp = self.quantity("Jp").to(x.dtype).unsqueeze(0).expand(batch_size, -1).clone() if self.has_snow else None
        bodies = None if self.bodies is None else self.bodies.initial_state(batch_size, x.dtype, x.device)
        return State(x, v, C, F, Jp, bodies=bodies)

    def observation_dim(self, with_target: bool = False) -> int:
        """Length of :meth:`observe`'s vector: ``2 * dim * n_groups``, plus ``7`` (2D) or ``15`` (3D) per free
        body (:func:`torchmpm.observations.body_observation`), plus ``dim`` with a target."""
        n_bodies = 0 if self.bodies is None else len(self.bodies)
        return observation_dim(self.dim, self.n_groups, with_target) + n_bodies * body_observation_dim(self.dim)

    def observe(self, state: State, target: Optional[TensorLike] = None) -> torch.Tensor:
        """Controller input for ``state``: :func:`torchmpm.observations.group_observation`.

        Returns:
            ``[B, obs_dim]``: mass-weighted centre of mass and mean velocity of each
            actuator group, then each free body's pose and velocity
            (:func:`torchmpm.observations.body_observation`), then ``target`` (``[B, dim]``
            or ``[dim]``) if given.
        """
        weights = group_weights(self.group, self.n_groups, self.mass, dtype=state.x.dtype)
        return self._observation(state, self._target(target, state), weights)

    def _observation(self, state: State, target: Optional[torch.Tensor], weights: torch.Tensor) -> torch.Tensor:
        if self.bodies is None:
            return group_observation(state.x, state.v, self.group, self.n_groups, target, weights=weights)
        b = state.bodies
        parts = [group_observation(state.x, state.v, self.group, self.n_groups, None, weights=weights),
                 body_observation(b.t, b.Q, b.u, b.w)]
        return torch.cat(parts + ([] if target is None else [target]), -1)

    def _target(self, target: Optional[TensorLike], state: State) -> Optional[torch.Tensor]:
        if target is None:
            return None
        t = torch.as_tensor(target, dtype=state.x.dtype, device=state.x.device)
        if t.dim() == 1:
            t = t.unsqueeze(0).expand(state.batch_size, -1)
        if tuple(t.shape) != (state.batch_size, self.dim):
            raise ValueError(f"target must have shape [{self.dim}] or [{state.batch_size}, {self.dim}], "
                             f"got {list(t.shape)}")
        return t

    # ------------------------------------------------------------------ actuation

    def actuation_stress(self, activation: torch.Tensor) -> torch.Tensor:
        """Material-space actuation stress ``strength * sum_k a[channel_k] basis_k``.

        Args:
            activation: ``[B, n_actuators]``.
        Returns:
            ``[B, N, dim, dim]``, zero for passive particles; differentiable in ``activation``.
        """
        B = activation.shape[0] if activation.dim() == 2 else -1
        act.check_activation(activation, B, self.n_actuators, "activation")
        return actuation_op.actuation_stress(activation, self.act_channel, self.act_basis, self.strength)

    def particle_activation(self, activation: torch.Tensor) -> torch.Tensor:
        """Per-particle scalar activation ``[B, N]`` (mean over a particle's channels, 0 if passive), for rendering.

        Args:
            activation: ``[B, n_actuators]`` or ``[n_actuators]``.
        """
        return act.particle_activation(activation, self.act_channel, self.n_actuators)

    # ------------------------------------------------------------------ stepping

    def _step_function(self, state: State, params: Dict[str, torch.Tensor], once: bool = True) -> Callable[..., tuple]:
        """The step of a rollout from ``state``: ``f(x, v, C, F, actuation, colliders[, Jp=])``.

        It returns ``(x, v, C, F)``, or ``(x, v, C, F, Jp)`` when given ``Jp`` (snow).
        With the compiled kernels (``step_fn`` is :func:`torchmpm.mpm_step`) and ``once``,
        the step arguments are checked once here (:func:`torchmpm.step.prepare_step`:
        bitwise the same results, less host time per step); otherwise ``step_fn`` gets
        every argument at every step. Either way the plastic parameters
        (:meth:`plastic_kwargs`) and the viscosity (:meth:`viscosity_kwargs`) are
        computed once per call of this method.
        """
        from ..step import mpm_step, prepare_step  # at call time: torchmpm imports this module

        scene = self.scene_kwargs()
        plastic = {**self.plastic_kwargs(), **self.viscosity_kwargs(), **self.field_kwargs()}
        # With free bodies the step must return the colliders' impulses, which mpm_step does not: its
        # prepared form does, with bitwise the same results.
        if self.step_fn is mpm_step and (once or self.bodies is not None):
            return prepare_step(*state[:4], **params, **plastic, **scene, Jp=state.Jp)
        step_fn = self.step_fn

        def step(x, v, C, F, actuation, colliders=None, impulses: bool = False, **Jp):
            extra = {} if colliders is None else {"colliders": colliders}
            if impulses:  # asked only with free bodies (coupled_step): step_fn must take it then
                extra["impulses"] = True
            return step_fn(x, v, C, F, **params, **plastic, actuation=actuation, **scene, **extra, **Jp)

        # What coupled_step reads of a step: dx, dt, the grid, gravity and the walls.
        from ..ops import validate

        step.config = validate.check_config(self.dim, state.batch_size, self.n_particles, dx=self.dx, dt=self.dt,
                                            grid_res=self.grid_res, gravity=self.gravity, bound=self.bound,
                                            friction=self.friction, material=None)
        return step

    def _step(self, t: int, state: State, step_fn: Callable[..., tuple], actuation: Optional[torch.Tensor]) -> State:
        try:
            cols = None if self.colliders is None else self.colliders.at(t)
            if self.bodies is not None:
                out, bodies = coupled_step(step_fn, state.x, state.v, state.C, state.F, self.bodies, state.bodies,
                                           colliders=cols, actuation=actuation, Jp=state.Jp)
                new = State(*out, bodies=bodies)
                return self._pin(new) if self.n_fixed else new
            jp = {} if state.Jp is None else {"Jp": state.Jp}
            out = step_fn(state.x, state.v, state.C, state.F, actuation, cols, **jp)
        except ValueError as exc:
            raise ValueError(f"step {t}: {exc}") from exc
        return self._pin(State(*out)) if self.n_fixed else State(*out)

    def _check_state(self, state: State) -> State:
        """``state`` if it fits this scene (particles, dim, ``Jp`` exactly with snow), else a ValueError."""
        if state.dim != self.dim or state.n_particles != self.n_particles:
            raise ValueError(f"state has {state.n_particles} particles in {state.dim}D but the simulator has "
                             f"{self.n_particles} in {self.dim}D")
        if self.has_snow and state.Jp is None:
            raise ValueError("state has no Jp but this scene has snow particles: their plastic volume ratio is part "
                             "of the state (State(x, v, C, F, Jp); initial_state() sets it)")
        if not self.has_snow and state.Jp is not None:
            raise ValueError("state carries Jp but no particle of this scene is snow; give State(x, v, C, F)")
        if state.Jp is not None and tuple(state.Jp.shape) != (state.batch_size, state.n_particles):
            raise ValueError(f"state.Jp must have shape [{state.batch_size}, {state.n_particles}], got "
                             f"{list(state.Jp.shape)}")
        if self.bodies is not None and state.bodies is None:
            raise ValueError(f"state has no bodies but this scene has {len(self.bodies)} free rigid "
                             f"{'body' if len(self.bodies) == 1 else 'bodies'}: their pose and velocity are part of "
                             f"the state (State(x, v, C, F, bodies=BodyState(...)); initial_state() sets it)")
        if self.bodies is None and state.bodies is not None:
            raise ValueError("state carries bodies but this simulator has none (Simulator(..., bodies=...)); "
                             "give State(x, v, C, F)")
        if state.bodies is not None:
            self.bodies.check_state(state.bodies, like=state.x, name="state.bodies")
        return state

    def _pin(self, s: State) -> State:
        # Fixed particles back to rest: x = rest position, v = 0, C = 0, F = I.
        m1 = self.fixed.view(1, -1, 1)
        m2 = self.fixed.view(1, -1, 1, 1)
        x0 = self.positions.to(s.x.dtype).unsqueeze(0)
        eye = torch.eye(self.dim, dtype=s.F.dtype, device=s.F.device)
        # A pinned snow particle keeps its initial Jp, as it keeps F = I.
        Jp = None if s.Jp is None else torch.where(self.fixed.view(1, -1), self.quantity("Jp").to(s.Jp.dtype), s.Jp)
        return State(torch.where(m1, x0, s.x), s.v.masked_fill(m1, 0.0), s.C.masked_fill(m2, 0.0),
                     torch.where(m2, eye, s.F), Jp)

    def step(self, state: State, activation: Optional[torch.Tensor] = None, *,
             actuation: Optional[torch.Tensor] = None, t: int = 0) -> State:
        """Advance ``state`` by one step.

        Args:
            state: :class:`State` with batch ``B``.
            activation: optional ``[B, n_actuators]`` controller activations (scaled by
                ``strength`` and the actuation basis).
            actuation: optional raw material-space stress ``[B, N, dim, dim]``
                (exclusive with ``activation``).
            t: the step index (which pose the colliders take).
        Returns:
            The next :class:`State`.
        """
        if activation is not None and actuation is not None:
            raise ValueError("give activation or actuation, not both")
        if activation is not None:
            act.check_activation(activation, state.batch_size, self.n_actuators, "activation")
            actuation = self.actuation_stress(activation.to(state.x.dtype))
        if self.colliders is not None:
            self.colliders.prepare(t, 1)
        state = self._check_state(as_state(state))
        return self._step(t, state, self._step_function(state, self.step_kwargs(), once=False), actuation)

    def rollout(self, state: Optional[State], steps: int, controller: Optional[Controller] = None, *,
                target: Optional[TensorLike] = None, record: Sequence[str] = (),
                callback: Optional[Callable[[int, State], None]] = None,
                checkpoint_every: Optional[int] = None, t0: int = 0,
                progress: Union[bool, ProgressBar] = False) -> RolloutResult:
        """Run ``steps`` steps from ``state`` (``None``: ``initial_state(1)``), driven by ``controller``.

        Each step ``t`` (``t0 <= t < t0 + steps``): ``obs = observe(state, target)``;
        ``a = controller(t, obs)`` (``[B, n_actuators]``); ``state = step(state, a)``.
        Controllers with ``uses_observation = False`` get an empty ``[B, 0]``
        observation (the observation is not computed for them). The loop is
        :func:`torchmpm.simulator.rollout.rollout`; before it, the stability check
        runs on the step arguments and ``state``'s velocity.

        Args:
            state: initial :class:`State`, or None for the rest state with ``B = 1``.
            steps: number of steps ``T >= 1``.
            controller: ``controller(t: int, obs: Tensor[B, obs_dim]) -> Tensor[B, n_actuators]``
                (an ``nn.Module`` from :mod:`torchmpm.controllers` or your own); None for no actuation.
            target: ``[dim]`` or ``[B, dim]``, appended to the observation.
            record: any of ``"x", "v", "C", "F"``, ``"Jp"`` (snow) (state after each step, stacked to
                ``[T, B, ...]``), ``"bodies"`` (free bodies: their poses and velocities after each step,
                :attr:`RolloutResult.bodies`), ``"observation"``, ``"activation"``.
            callback: ``callback(t, state_after_step_t)``, called once per step during
                the forward pass (never during checkpoint recomputation). Do not use it
                to build a loss: its tensors are not part of what is checkpointed.
            checkpoint_every: ``k``: keep only every k-th state and recompute each
                k-step segment during backward (``torch.utils.checkpoint``), so memory
                grows like ``T / k`` states plus one segment's graph, for about twice
                the time. Gradients equal the un-checkpointed ones (bitwise, plastic
                state and free bodies included: each segment's input carries ``Jp`` and
                the body state). Recorded tensors
                are still kept in full.
            t0: step index of the first step (what the controller sees).
            progress: True (or a :class:`ProgressBar`) to show forward progress.
        Returns:
            :class:`RolloutResult` with the final state and what was recorded.

        An open-loop controller (``activation_table``) on the CPU, without ``record``,
        ``callback``, ``progress``, checkpoints, colliders, free bodies or pinned particles, in an
        elastic one-material scene without viscosity, runs the whole rollout as one autograd node
        (:mod:`torchmpm.simulator.open_loop`): bitwise the same state and gradients,
        less host time per step.
        """
        if state is None:
            state = self.initial_state(1)
        state = self._check_state(as_state(state))
        if controller is not None and self.n_actuators == 0:
            raise ValueError("a controller was given but this simulator has no actuators (n_actuators=0)")
        params = self.step_kwargs()
        self.check_stability(params, velocity=state.v)
        if self.colliders is not None:
            self.colliders.prepare(t0, steps)  # poses of a learnable trajectory: once, outside the checkpoints
        target_t = self._target(target, state)
        # Built once, outside the checkpointed segments, and only when observed.
        weights = (group_weights(self.group, self.n_groups, self.mass, dtype=state.x.dtype)
                   if needs_observation(controller, record) else None)
        B = state.batch_size

        def observe(s: State) -> torch.Tensor:
            return self._observation(s, target_t, weights)

        def check_action(a: torch.Tensor, s: State) -> torch.Tensor:
            act.check_activation(a, B, self.n_actuators, controller)
            return a.to(s.x.dtype)

        step_fn = self._step_function(state, params)
        channel, basis, strength = self.act_channel, self.act_basis, self.strength  # check_action checked `a`
        from ..step import PreparedStep  # at call time, as in _step_function

        if (controller is not None and not record and callback is None and not progress and self.colliders is None
                and self.bodies is None and not self.n_fixed and isinstance(step_fn, PreparedStep) and not step_fn.has_viscosity
                and (checkpoint_every is None or not torch.is_grad_enabled())):
            # An open-loop controller's table drives the whole rollout as one autograd node.
            check_rollout_args(steps, checkpoint_every, record, controller, None)

            def make_table() -> Optional[torch.Tensor]:
                table = open_loop_table(controller, t0, steps, B)
                if table is not None:
                    act.check_activation(table[0], B, self.n_actuators, controller)
                return table

            final = fused_rollout(step_fn, state, make_table, channel, basis, strength, t0)
            if final is not None:
                return RolloutResult(final, steps=steps)

        def step(t: int, s: State, a: Optional[torch.Tensor]) -> State:
            S = None if a is None else actuation_op.actuation_stress(a, channel, basis, strength)
            return self._step(t, s, step_fn, S)

        return rollout(step, state, steps, controller=controller, observe=observe, check_action=check_action,
                       record=record, callback=callback, checkpoint_every=checkpoint_every, t0=t0,
                       progress=progress)

    def forward(self, state: Optional[State], steps: int, controller: Optional[Controller] = None,
                **kwargs) -> RolloutResult:
        """Same as :meth:`rollout`."""
        return self.rollout(state, steps, controller, **kwargs)

    def extra_repr(self) -> str:
        params = [n[4:] for n, _ in self.named_parameters(recurse=False) if n.startswith("raw_")]
        return (f"dim={self.dim}, n_particles={self.n_particles}, grid_res={self.grid_res}, dx={self.dx:.6g}, "
                f"dt={self.dt:.6g}, materials={self.materials}, n_groups={self.n_groups}, "
                f"n_actuators={self.n_actuators}, strength={self.strength}, n_fixed={self.n_fixed}, parameters={params}")
