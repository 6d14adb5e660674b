"""The model's facts that a robot, a simulator and a user of the bare step share.

One home for each: the Lamé parameters from ``(E, nu)``, the per-particle
arguments of :func:`torchmpm.mpm_step`, the rest state, and the one time-step
stability criterion (:func:`check_stability`, :func:`max_stable_dt`).
:class:`torchmpm.robot.Robot` and :class:`torchmpm.Simulator` both call these;
so can a hand-written loop over :func:`torchmpm.mpm_step`::

    kw = robot.step_kwargs()
    torchmpm.physics.check_stability(dt=dt, dx=dx, **kw)   # once, before the loop

The step itself does not check stability: a check per step would cost a host
synchronisation and break ``torch.compile``.
"""
from __future__ import annotations

import math
from typing import Dict, Optional, Tuple, Union

import torch

__all__ = ["lame_parameters", "particle_step_kwargs", "rest_state", "wave_speed", "max_stable_dt",
           "check_stability", "DEFAULT_CFL_LIMIT"]

Number = Union[torch.Tensor, float]

#: Cells per step the fastest signal may cross (see :func:`check_stability`).
DEFAULT_CFL_LIMIT = 1.0


def lame_parameters(E: Number, nu: Number) -> Tuple[Number, Number]:
    """Lamé parameters from Young's modulus and Poisson's ratio (docs/physics.md).

    ``mu = E / (2 (1 + nu))``, ``lam = E nu / ((1 + nu)(1 - 2 nu))``.

    Args:
        E, nu: tensors of any (broadcastable) shape ``[...]``, or numbers.
    Returns:
        ``(mu, lam)``, shape ``[...]``; differentiable in ``E`` and ``nu``.
    """
    return E / (2.0 * (1.0 + nu)), E * nu / ((1.0 + nu) * (1.0 - 2.0 * nu))


def particle_step_kwargs(*, volume: torch.Tensor, mass: Optional[torch.Tensor] = None,
                         density: Optional[torch.Tensor] = None, E: Optional[torch.Tensor] = None,
                         nu: Optional[torch.Tensor] = None, mu: Optional[torch.Tensor] = None,
                         lam: Optional[torch.Tensor] = None) -> Dict[str, torch.Tensor]:
    """The per-particle arguments of :func:`torchmpm.mpm_step`: ``dict(mass, volume, mu, lam)``.

    Args:
        volume: ``[N]`` initial particle volume ``V_p``.
        mass or density: ``[N]``; ``mass = density * volume`` when a density is given.
        E and nu, or mu and lam: ``[N]`` Young's modulus and Poisson's ratio
            (turned into Lamé parameters by :func:`lame_parameters`), or the Lamé
            parameters themselves.
    Returns:
        ``{"mass", "volume", "mu", "lam"}``, each ``[N]``, differentiable in the inputs.
    """
    if (mass is None) == (density is None):
        raise ValueError("give exactly one of mass and density")
    if (mu is None) != (lam is None) or (E is None) != (nu is None) or (mu is None) == (E is None):
        raise ValueError("give E and nu, or mu and lam")
    if mu is None:
        mu, lam = lame_parameters(E, nu)
    if mass is None:
        mass = density * volume
    return {"mass": mass, "volume": volume, "mu": mu, "lam": lam}


def rest_state(positions: torch.Tensor, batch_size: int = 1, velocity: Optional[torch.Tensor] = None, *,
               dtype: Optional[torch.dtype] = None,
               device: Optional[Union[str, torch.device]] = None) -> Tuple[torch.Tensor, ...]:
    """The state a body starts from: ``x`` = positions, ``v`` = velocity, ``C = 0``, ``F = I``.

    Args:
        positions: ``[N, dim]``.
        batch_size: ``B >= 1`` copies.
        velocity: ``[dim]``, ``[N, dim]`` or ``[B, N, dim]`` (anything that broadcasts to
            ``[B, N, dim]``); default zero.
        dtype, device: of the result (default: those of ``positions``).
    Returns:
        ``(x [B, N, dim], v [B, N, dim], C [B, N, dim, dim], F [B, N, dim, dim])``: fresh
        contiguous tensors, differentiable in ``positions`` and ``velocity``.
    """
    if not isinstance(batch_size, int) or isinstance(batch_size, bool) or batch_size < 1:
        raise ValueError(f"batch_size must be an int >= 1, got {batch_size!r}")
    if positions.dim() != 2:
        raise ValueError(f"positions must have shape [N, dim], got {list(positions.shape)}")
    B, (N, dim) = batch_size, positions.shape
    x0 = positions.to(dtype=dtype or positions.dtype, device=device or positions.device)
    # clone, not contiguous(): a [1, N, dim] view is already contiguous and would alias positions.
    x = x0.unsqueeze(0).expand(B, N, dim).clone(memory_format=torch.contiguous_format)
    if velocity is None:
        v = x.new_zeros(B, N, dim)
    else:
        vel = torch.as_tensor(velocity).to(dtype=x.dtype, device=x.device)
        try:
            v = torch.broadcast_to(vel, (B, N, dim)).clone(memory_format=torch.contiguous_format)
        except RuntimeError:
            raise ValueError(f"velocity must have shape [{dim}], [{N}, {dim}] or [{B}, {N}, {dim}] (or broadcast "
                             f"to it), got {list(vel.shape)}") from None
    C = x.new_zeros(B, N, dim, dim)
    F = torch.eye(dim, dtype=x.dtype, device=x.device).expand(B, N, dim, dim).clone(memory_format=torch.contiguous_format)
    return x, v, C, F


def wave_speed(*, mass: torch.Tensor, volume: torch.Tensor, mu: torch.Tensor, lam: torch.Tensor) -> torch.Tensor:
    """Speed of the fastest (pressure) elastic wave, ``sqrt((lam + 2 mu) / rho)`` with ``rho = mass / volume``.

    Args:
        mass, volume, mu, lam: ``[N]`` or ``[B, N]`` (broadcastable).
    Returns:
        ``[N]`` or ``[B, N]``; ``lam + 2 mu < 0`` (an unphysical material) counts as 0.
    """
    return torch.sqrt(torch.clamp(lam + 2.0 * mu, min=0.0) / (mass / volume))


def _fastest_signal(mass, volume, mu, lam, velocity, c=None) -> Tuple[float, float, float]:
    # (c_p + |v_p|, c_p, |v_p|) of the particle where the sum is largest (a NaN counts as largest);
    # c: the particles' wave_speed, when the caller has it already.
    with torch.no_grad():
        if c is None:
            c = wave_speed(mass=mass.detach(), volume=volume.detach(), mu=mu.detach(), lam=lam.detach())
        speed = torch.zeros_like(c) if velocity is None else velocity.detach().to(c.dtype).norm(dim=-1)
        c, speed = torch.broadcast_tensors(c, speed)
        total = (c + speed).reshape(-1)
        if total.numel() == 0:
            return 0.0, 0.0, 0.0
        i = int(torch.argmax(torch.nan_to_num(total, nan=math.inf)))
        return float(total[i]), float(c.reshape(-1)[i]), float(speed.reshape(-1)[i])


def _viscous_dim(dim: Optional[int], velocity: Optional[torch.Tensor]) -> int:
    # The space dimension of the viscous term: given, or the velocity's last axis.
    if dim is None and velocity is not None:
        dim = velocity.shape[-1]
    if isinstance(dim, bool) or dim not in (2, 3):
        raise ValueError(f"dim must be 2 or 3 where a viscosity is given (its term is 4 dim dt eta / (rho dx^2)); "
                         f"give dim= or velocity [N, dim], got dim={dim!r}")
    return int(dim)


def _worst_rate(dx: float, mass, volume, mu, lam, velocity, viscosity, dim: int,
                c=None) -> Tuple[float, float, float, float]:
    # With a viscosity: the particle's cells per unit time, (c_p + |v_p|) / dx + 4 dim eta_p / (rho_p dx^2),
    # where it is largest (a NaN counts as largest); returns (that rate, c_p, |v_p|, the viscous part).
    with torch.no_grad():
        if c is None:
            c = wave_speed(mass=mass.detach(), volume=volume.detach(), mu=mu.detach(), lam=lam.detach())
        speed = torch.zeros_like(c) if velocity is None else velocity.detach().to(c.dtype).norm(dim=-1)
        rho = mass.detach().to(c.dtype) / volume.detach().to(c.dtype)
        eta = torch.as_tensor(viscosity).detach().to(dtype=c.dtype, device=c.device)
        diffusion = (4.0 * dim) * eta / (rho * dx * dx)
        c, speed, diffusion = torch.broadcast_tensors(c, speed, diffusion)
        rate = ((c + speed) / dx + diffusion).reshape(-1)
        if rate.numel() == 0:
            return 0.0, 0.0, 0.0, 0.0
        i = int(torch.argmax(torch.nan_to_num(rate, nan=math.inf)))
        return (float(rate[i]), float(c.reshape(-1)[i]), float(speed.reshape(-1)[i]),
                float(diffusion.reshape(-1)[i]))


def max_stable_dt(*, dx: float, mass: torch.Tensor, volume: torch.Tensor, mu: torch.Tensor, lam: torch.Tensor,
                  velocity: Optional[torch.Tensor] = None, cfl_limit: float = DEFAULT_CFL_LIMIT,
                  viscosity: Optional[Number] = None, dim: Optional[int] = None, **_ignored) -> float:
    """The largest ``dt`` that :func:`check_stability` accepts.

    Args:
        dx: grid spacing.
        mass, volume, mu, lam: ``[N]`` or ``[B, N]`` per-particle step arguments.
        velocity: optional ``[N, dim]`` or ``[B, N, dim]`` particle velocities.
        cfl_limit: cells per step.
        viscosity: optional ``[N]``, ``[B, N]`` or a number: the step's Kelvin-Voigt
            viscosity (see :func:`check_stability`).
        dim: 2 or 3, needed with a viscosity unless ``velocity`` gives it.
        **_ignored: other step arguments, so ``max_stable_dt(dx=dx, **robot.step_kwargs())`` works.
    Returns:
        ``cfl_limit * dx / max_p(c_p + |v_p|)``, with a viscosity
        ``cfl_limit / max_p((c_p + |v_p|) / dx + 4 dim eta_p / (rho_p dx^2))`` (the
        criterion is linear in ``dt``); ``inf`` when nothing moves, propagates or diffuses.
    """
    if viscosity is not None:
        rate, _, _, _ = _worst_rate(dx, mass, volume, mu, lam, velocity, viscosity, _viscous_dim(dim, velocity))
        return math.inf if rate == 0 else cfl_limit / rate
    total, _, _ = _fastest_signal(mass, volume, mu, lam, velocity)
    return math.inf if total == 0 else cfl_limit * dx / total


def check_stability(*, dt: float, dx: float, mass: torch.Tensor, volume: torch.Tensor, mu: torch.Tensor,
                    lam: torch.Tensor, velocity: Optional[torch.Tensor] = None,
                    cfl_limit: Optional[float] = DEFAULT_CFL_LIMIT, particle_wave_speed: Optional[torch.Tensor] = None,
                    viscosity: Optional[Number] = None, dim: Optional[int] = None, **_ignored) -> None:
    """Raise ``ValueError`` if ``dt`` is too large for the material and grid (the CFL condition).

    The criterion: for every particle ``p``,
    ``(c_p + |v_p|) dt / dx <= cfl_limit`` with ``c_p = sqrt((lam_p + 2 mu_p) / rho_p)``.

    Why this one: an explicit MPM step moves information by one grid cell at most
    (a particle only talks to the 3^dim nodes around it, and each node to the
    particles around it). The fastest signal in an elastic solid is the
    pressure wave, whose speed is ``sqrt((lam + 2 mu) / rho)`` (the shear wave,
    ``sqrt(mu / rho)``, and the bar wave, ``sqrt(E / rho)``, are slower); the
    material also carries it with its own velocity, so the two speeds add, as in
    the usual MPM time-step rule ``dt = CFL dx / max(c + |v|)``. ``cfl_limit = 1``
    is the limit of that argument: with quadratic B-splines a step of more than a
    cell per step is unstable; smaller values leave a margin. Large
    deformations stiffen Neo-Hookean material, so a rollout near the limit can
    still blow up: the check is necessary, not sufficient.

    With a Kelvin-Voigt viscosity ``eta_p`` (docs/physics.md) the explicit
    viscous term diffuses momentum too, and the criterion is one combined number
    per particle, ``dt (c_p + |v_p|) / dx + 4 dim dt eta_p / (rho_p dx^2) <=
    cfl_limit`` (``rho_p = m_p / V_p``): the elastic check above when
    ``eta_p = 0``. Its viscous part grows like ``1 / dx^2``, so refining the grid
    tightens the step fastest where the viscosity dominates.

    The check syncs with the device once: call it before a rollout, not per step.

    Args:
        dt: time step. dx: grid spacing.
        mass, volume, mu, lam: ``[N]`` or ``[B, N]`` per-particle step arguments.
        velocity: optional ``[N, dim]`` or ``[B, N, dim]`` particle velocities (the
            initial state's); default: a body at rest.
        cfl_limit: cells per step, ``> 0``; ``None`` skips the check.
        particle_wave_speed: optional :func:`wave_speed` of these arguments (``[N]`` or
            ``[B, N]``), where the caller keeps it from an earlier check (a simulator
            whose material did not change); default: computed here.
        viscosity: optional ``[N]``, ``[B, N]`` or a number, the step's viscosity
            ``eta_p`` (Pa s); None: none (the elastic criterion alone).
        dim: 2 or 3, needed with a viscosity unless ``velocity`` gives it.
        **_ignored: other step arguments, so ``check_stability(dt=dt, dx=dx, **robot.step_kwargs())`` works.
    Raises:
        ValueError: naming the speeds, the cells per step, the largest stable
            ``dt`` and the ways out.
    """
    if cfl_limit is None:
        return
    if isinstance(cfl_limit, bool) or not (isinstance(cfl_limit, (int, float)) and 0 < cfl_limit < math.inf):
        raise ValueError(f"cfl_limit must be a finite number > 0 or None, got {cfl_limit!r}")
    if viscosity is not None:
        return _check_viscous_stability(dt, dx, mass, volume, mu, lam, velocity, cfl_limit, particle_wave_speed,
                                        viscosity, _viscous_dim(dim, velocity))
    total, c, speed = _fastest_signal(mass, volume, mu, lam, velocity, particle_wave_speed)
    cells = total * dt / dx
    if not math.isfinite(total):
        raise ValueError(f"the elastic wave speed sqrt((lam + 2 mu) / rho) plus the initial particle speed is "
                         f"{total} for some particle (an infinite lam from nu = 0.5, a zero density or a "
                         f"non-finite velocity?); no dt is stable")
    if not cells <= cfl_limit:
        mostly = ("wave speed: a larger dx or a softer or denser material helps" if c >= speed
                  else "particle speed: a slower initial velocity helps")
        raise ValueError(
            f"dt={dt} is too large for this material and grid: the elastic wave speed sqrt((lam + 2 mu) / rho) "
            f"= {c:.4g} plus the initial particle speed {speed:.4g} crosses {cells:.4g} cells per step, more "
            f"than cfl_limit={cfl_limit}; use dt <= {cfl_limit * dx / total:.3g} (mostly the {mostly}), or "
            f"pass cfl_limit=None to skip the check")


def _check_viscous_stability(dt: float, dx: float, mass, volume, mu, lam, velocity, cfl_limit: float,
                             particle_wave_speed, viscosity, dim: int) -> None:
    # check_stability's combined criterion with a viscosity; the message names the larger term.
    rate, c, speed, diffusion = _worst_rate(dx, mass, volume, mu, lam, velocity, viscosity, dim,
                                            particle_wave_speed)
    if not math.isfinite(rate):
        raise ValueError(f"the elastic wave speed plus the initial particle speed, or the viscous term "
                         f"4 dim eta / (rho dx^2), is {rate} per unit time for some particle (an infinite lam "
                         f"from nu = 0.5, a zero density, a non-finite velocity or viscosity?); no dt is stable")
    cells = rate * dt
    # A few ulps of slack, so that dt = max_stable_dt(...) passes its own check.
    if cells <= cfl_limit * (1.0 + 4.0 * 2.0 ** -52):
        return
    elastic, viscous = (c + speed) * dt / dx, diffusion * dt
    if viscous > elastic:
        mostly = ("viscosity: its term 4 dim dt eta / (rho dx^2) is the larger one; a smaller viscosity, a "
                  "denser material or a larger dx helps (it scales as 1 / dx^2)")
    elif c >= speed:
        mostly = "wave speed: a larger dx or a softer or denser material helps"
    else:
        mostly = "particle speed: a slower initial velocity helps"
    raise ValueError(
        f"dt={dt} is too large for this material, viscosity and grid: the elastic wave speed "
        f"sqrt((lam + 2 mu) / rho) = {c:.4g} plus the initial particle speed {speed:.4g} crosses {elastic:.4g} "
        f"cells per step and the viscosity adds 4 dim dt eta / (rho dx^2) = {viscous:.4g}, together {cells:.4g}, "
        f"more than cfl_limit={cfl_limit}; use dt <= {cfl_limit / rate:.3g} (mostly the {mostly}), or pass "
        f"cfl_limit=None to skip the check")
