"""The rigid collider: a shape in its own frame placed by a pose, with a velocity and a friction
(docs/physics.md, "Colliders").

A point ``x`` has frame coordinates ``y = Q^T (x - t)`` (translation ``t`` ``[dim]``,
rotation ``Q`` ``[dim, dim]``); the collider moves with linear velocity ``u``
``[dim]`` and angular velocity ``w`` (a scalar in 2D, ``[3]`` in 3D). Pose and
velocity may be tensors with ``requires_grad`` and may carry a leading batch
dimension ``[B, ...]``; the step gives them gradients.

:class:`Collider` holds the pose and declares what each shape
(:mod:`torchmpm.colliders.shapes`) owns: its kernel kind and packed fields, its
signed distance in plain PyTorch (the reference's), and its export mesh.
"""
from __future__ import annotations

import copy
import math
from typing import ClassVar, Dict, List, Optional, Sequence, Tuple

import numpy as np
import torch

from .rotations import TensorLike, axis_angle_to_matrix, quaternion_to_matrix, rotation_2d

#: name -> shape class, filled as the shape classes are defined (:data:`torchmpm.colliders.SHAPES`).
_SHAPE_CLASSES: Dict[str, type] = {}


# --- pose validation --------------------------------------------------------------------------------------------

def _float_tensor(name: str, value, what: str) -> torch.Tensor:
    if isinstance(value, torch.Tensor):
        if value.dtype not in (torch.float32, torch.float64):
            raise TypeError(f"{name} must be a float32 or float64 tensor ({what}), got dtype {value.dtype}")
        return value
    try:
        return torch.as_tensor(value, dtype=torch.float64)
    except (TypeError, ValueError, RuntimeError) as exc:
        raise TypeError(f"{name} must be a tensor or numbers ({what}), got {type(value).__name__}") from exc


def _pose_field(name: str, value, tail: Tuple[int, ...], what: str, check_values: bool = True) -> torch.Tensor:
    """``value`` as a tensor of shape ``tail`` or ``[B, *tail]``; finite unless ``check_values`` is off."""
    t = _float_tensor(name, value, what)
    if tuple(t.shape) != tail and not (t.dim() == len(tail) + 1 and tuple(t.shape[1:]) == tail and t.shape[0] >= 1):
        tail_s = ", ".join(str(s) for s in tail)
        want = f"[{tail_s}] or [B, {tail_s}]" if tail else "[] (a scalar) or [B]"
        raise ValueError(f"{name} must have shape {want} ({what}), got {list(t.shape)}")
    if check_values:
        with torch.no_grad():
            if not bool(torch.isfinite(t).all()):
                raise ValueError(f"{name} must be finite ({what})")
    return t


def _rotation_from(kind: str, value, dim: int):
    """The rotation matrix given by an angle (2D), a rotation vector or a quaternion (3D).

    Plain numbers give plain numbers (nested lists), tensors give a differentiable tensor.
    """
    if kind == "angle":
        if dim != 2:
            raise ValueError("angle is for 2D colliders; use axis_angle or quaternion in 3D")
        R = rotation_2d(_pose_field("angle", value, (), "radians"))
    elif kind in ("axis_angle", "quaternion"):
        if dim != 3:
            raise ValueError(f"{kind} is for 3D colliders; use angle in 2D")
        R = (axis_angle_to_matrix(_pose_field(kind, value, (3,), "rotation vector")) if kind == "axis_angle"
             else quaternion_to_matrix(_pose_field(kind, value, (4,), "(w, x, y, z)")))
    else:
        raise TypeError(f"unexpected rotation argument {kind!r}")
    return R if isinstance(value, torch.Tensor) else R.tolist()


class Collider:
    """A rigid collider: a shape in its own frame, a pose, a velocity and a friction.

    Args:
        dim: 2 or 3.
        position: ``t``, ``[dim]`` or ``[B, dim]``: the frame's origin in world coordinates.
        rotation: ``Q``, ``[dim, dim]`` or ``[B, dim, dim]``, a rotation matrix (identity if None);
            its columns are the frame's axes in world coordinates.
        velocity: ``u``, ``[dim]`` or ``[B, dim]`` (zero if None).
        angular_velocity: ``w``, about ``t``: ``[]`` or ``[B]`` in 2D, ``[3]`` or ``[B, 3]`` in 3D.
        friction: ``0`` (frictionless), ``c > 0`` (Coulomb), or ``float("inf")`` (sticky).
        angle: 2D only, instead of ``rotation``: ``[]`` or ``[B]`` radians.
        axis_angle: 3D only, instead of ``rotation``: ``[3]`` or ``[B, 3]`` rotation vector.
        quaternion: 3D only, instead of ``rotation``: ``[4]`` or ``[B, 4]``, ``(w, x, y, z)``.

    Collider velocity at a point ``x``: ``v_c = u + w x (x - t)``. The step uses
    the pose as given; moving the collider between steps is the caller's job
    (:meth:`advanced`, or ``Simulator(colliders=...)``).
    """

    #: The key of the shape in :data:`torchmpm.colliders.SHAPES` (set by each concrete shape).
    name: ClassVar[str] = ""
    #: The kernel's collider kind (``TORCHMPM_COLLIDER_KINDS`` in ``csrc/include/torchmpm/colliders.h``)
    #: and its id; shapes sharing a kind share its fields.
    kind: ClassVar[str] = ""
    kind_id: ClassVar[int] = -1
    #: The packed shape fields ``(name, size)`` in row order, as the kernel reads them.
    fields: ClassVar[Tuple[Tuple[str, int], ...]] = ()
    #: The scene dimensions the shape exists in.
    dims: ClassVar[Tuple[int, ...]] = (2, 3)
    uses_rotation: ClassVar[bool] = True

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        if "name" not in cls.__dict__:
            return
        if not cls.kind or cls.kind_id < 0 or not cls.fields:
            raise TypeError(f"shape class {cls.__name__} (name {cls.name!r}) must define kind, kind_id and fields")
        if cls.name in _SHAPE_CLASSES:
            raise TypeError(f"shape name {cls.name!r} of {cls.__name__} is taken by "
                            f"{_SHAPE_CLASSES[cls.name].__name__}")
        _SHAPE_CLASSES[cls.name] = cls

    def __init__(self, dim: int, *, position: TensorLike, rotation: Optional[TensorLike] = None,
                 velocity: Optional[TensorLike] = None, angular_velocity: Optional[TensorLike] = None,
                 friction: float = 0.0, angle: Optional[TensorLike] = None,
                 axis_angle: Optional[TensorLike] = None, quaternion: Optional[TensorLike] = None):
        if dim not in (2, 3):
            raise ValueError(f"{type(self).__name__}: dim must be 2 or 3, got {dim!r}")
        self.dim = dim
        given = [k for k, v in (("rotation", rotation), ("angle", angle), ("axis_angle", axis_angle),
                                ("quaternion", quaternion)) if v is not None]
        if len(given) > 1:
            raise ValueError(f"{type(self).__name__}: give at most one of rotation, angle, axis_angle, quaternion; "
                             f"got {given}")
        if given and not self.uses_rotation:
            raise ValueError(f"{type(self).__name__} has no rotation (its normal is a world vector); got {given[0]}")
        if angle is not None:
            rotation = _rotation_from("angle", angle, dim)
        elif axis_angle is not None:
            rotation = _rotation_from("axis_angle", axis_angle, dim)
        elif quaternion is not None:
            rotation = _rotation_from("quaternion", quaternion, dim)
        self.friction = self._check_friction(friction)
        self.t = self.u = self.Q = self.w = None
        self._set_pose(position, rotation, velocity, angular_velocity)

    @staticmethod
    def _check_friction(friction) -> float:
        if isinstance(friction, torch.Tensor):
            friction = float(friction)
        if not isinstance(friction, (int, float)) or math.isnan(friction) or friction < 0:
            raise ValueError(f"friction must be >= 0 (float('inf') for sticky), got {friction!r}")
        return float(friction)

    def _set_pose(self, position, rotation, velocity, angular_velocity, check_values: bool = True) -> None:
        # check_values: finite values and a rotation matrix (each a host synchronisation on a GPU);
        # the shapes are always checked.
        d = self.dim
        name = type(self).__name__
        cv = check_values
        t = _pose_field(f"{name}.position", position, (d,), "translation t", cv)
        Q = (torch.eye(d, dtype=t.dtype, device=t.device) if rotation is None
             else _pose_field(f"{name}.rotation", rotation, (d, d), "rotation matrix Q", cv))
        u = (torch.zeros(d, dtype=t.dtype, device=t.device) if velocity is None
             else _pose_field(f"{name}.velocity", velocity, (d,), "linear velocity u", cv))
        w_tail = () if d == 2 else (3,)
        w = (torch.zeros(w_tail, dtype=t.dtype, device=t.device) if angular_velocity is None
             else _pose_field(f"{name}.angular_velocity", angular_velocity, w_tail,
                              "angular velocity w: a scalar in 2D, 3 numbers in 3D", cv))
        batches = {f: v.shape[0] for f, v, n in (("position", t, 1), ("rotation", Q, 2), ("velocity", u, 1),
                                                 ("angular_velocity", w, len(w_tail))) if v.dim() > n}
        if len(set(batches.values())) > 1:
            raise ValueError(f"{name}: batched pose fields disagree on the batch size: {batches}")
        devices = {str(v.device) for v in (t, Q, u, w)}
        if len(devices) > 1:
            raise ValueError(f"{name}: pose and velocity tensors are on different devices: {sorted(devices)}")
        err, det = 0.0, 1.0
        if check_values:
            with torch.no_grad():
                Qd = Q.detach().to(torch.float64)
                eye = torch.eye(d, dtype=torch.float64, device=Qd.device)
                err = float((Qd.transpose(-1, -2) @ Qd - eye).abs().max())
                det = float(torch.linalg.det(Qd).min())
        if err > 1e-4 or det <= 0:
            raise ValueError(f"{name}.rotation must be a rotation matrix (Q^T Q = I, det Q = +1); "
                             f"got max |Q^T Q - I| = {err:.3g}, det = {det:.3g}")
        self.t, self.Q, self.u, self.w = t, Q, u, w
        # Fields built from plain numbers (float64 on the CPU here) take the step's dtype and
        # device; tensors the caller passed must already match x's.
        self._flexible = {f for f, v in (("t", position), ("Q", rotation), ("u", velocity),
                                         ("w", angular_velocity)) if not isinstance(v, torch.Tensor)}
        self.batch = next(iter(batches.values())) if batches else None
        self._cast_cache = {}  # reset with every pose: a with_pose copy starts its own
        self._packed_row_cache = {}  # likewise the packed row of a pose of plain numbers (packing.py)

    def with_pose(self, position: Optional[TensorLike] = None, rotation: Optional[TensorLike] = None,
                  velocity: Optional[TensorLike] = None, angular_velocity: Optional[TensorLike] = None,
                  check_values: bool = True, **kwargs) -> "Collider":
        """A copy with the given pose / velocity fields replaced (the others kept).

        ``angle=``, ``axis_angle=`` or ``quaternion=`` may replace ``rotation``.
        ``check_values=False`` skips the finite-value and rotation-matrix checks (shapes are
        still checked): for poses a program builds every step (they would synchronise a GPU).
        """
        out = copy.copy(self)
        if kwargs:
            unknown = set(kwargs) - {"angle", "axis_angle", "quaternion"}
            if unknown:
                raise TypeError(f"with_pose got unexpected arguments {sorted(unknown)}")
            if rotation is not None or len(kwargs) > 1:
                raise ValueError("give at most one of rotation, angle, axis_angle, quaternion")
            (k, v), = kwargs.items()
            rotation = _rotation_from(k, v, self.dim)
        if rotation is not None and not self.uses_rotation:
            raise ValueError(f"{type(self).__name__} has no rotation")
        out._set_pose(self._kept("t") if position is None else position,
                      self._kept("Q") if rotation is None else rotation,
                      self._kept("u") if velocity is None else velocity,
                      self._kept("w") if angular_velocity is None else angular_velocity, check_values)
        return out

    def _kept(self, field: str):
        # A field built from plain numbers stays plain numbers (cast to the step's dtype later).
        t = getattr(self, field)
        return t.tolist() if field in self._flexible else t

    def advanced(self, dt: float) -> "Collider":
        """The collider moved rigidly by its velocity over ``dt``: ``t += dt u``, ``Q <- rot(dt w) Q``."""
        flex = self._flexible
        t = self.t + dt * self.u
        t = t.tolist() if {"t", "u"} <= flex else t
        if not self.uses_rotation:
            return self.with_pose(position=t)
        R = rotation_2d(dt * self.w) if self.dim == 2 else axis_angle_to_matrix(dt * self.w)
        Q = R @ self.Q
        return self.with_pose(position=t, rotation=Q.tolist() if {"Q", "w"} <= flex else Q)

    def pose_tensors(self, dtype: torch.dtype, device) -> Tuple[torch.Tensor, ...]:
        """``(t [Bc, dim], Q [Bc, dim, dim], u [Bc, dim], w)`` in ``dtype`` on ``device``; ``w`` is
        ``[Bc]`` in 2D, ``[Bc, 3]`` in 3D; ``Bc`` is the pose batch (1 when unbatched)."""
        d, Bc = self.dim, self.batch or 1
        cache = self._cast_cache  # fields built from numbers: cast once per dtype/device

        def cast(v):
            if not any(v is getattr(self, f) for f in self._flexible):
                return v.to(dtype=dtype, device=device)
            key = (id(v), dtype, str(device))
            if key not in cache:
                cache[key] = v.to(dtype=dtype, device=device)
            return cache[key]

        w_tail = () if d == 2 else (3,)
        return (cast(self.t).reshape(-1, d).expand(Bc, d), cast(self.Q).reshape(-1, d, d).expand(Bc, d, d),
                cast(self.u).reshape(-1, d).expand(Bc, d), cast(self.w).reshape(-1, *w_tail).expand(Bc, *w_tail))

    # --- what each shape owns (subclasses) ---------------------------------------------------------------------

    def field_values(self, data_offset: int) -> Dict[str, Sequence[float]]:
        """The shape's packed fields by name (:attr:`fields`), each at most its size (zero-padded by
        :func:`torchmpm.colliders.packing.pack_colliders`); ``data_offset``: where this collider's
        samples start in the step's flat sample buffer."""
        raise NotImplementedError(f"{type(self).__name__} does not define field_values")

    def samples(self) -> Optional[torch.Tensor]:
        """The flat float64 height / SDF samples of a sampled shape, else None."""
        return None

    def local_signed_distance(self, y: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
        """Signed distance ``phi`` ``[...]`` and an unnormalised gradient ``g`` ``[..., dim]`` at frame
        coordinates ``y`` ``[..., dim]``, in plain PyTorch (the reference's; the kernels' is
        ``local_sdf`` in ``csrc/include/torchmpm/colliders.h``). ``phi = inf``: no contact."""
        raise NotImplementedError(f"{type(self).__name__} does not define local_signed_distance")

    def distance_and_normal(self, r: torch.Tensor, Q: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
        """``(phi [Bc, M], n [Bc, M, dim])``: signed distance and world unit normal at the offsets
        ``r = x - t`` ``[Bc, M, dim]`` of world points from the frame's origin, ``Q`` ``[Bc, dim, dim]``.

        ``n = Q g / |Q g|`` for the local gradient ``g`` at ``y = Q^T r``; where ``g = 0`` (a
        sphere's centre, a capsule's axis) the frame's axis 1.
        """
        y = torch.einsum("bji,bmj->bmi", Q, r)  # Q^T r
        phi, g = self.local_signed_distance(y)
        e1 = torch.zeros(self.dim, dtype=r.dtype, device=r.device)
        e1[1] = 1.0
        g = torch.where((g == 0).all(-1, keepdim=True), e1, g)
        m = torch.einsum("bij,bmj->bmi", Q, g)  # grad_x phi = Q grad_y phi
        return phi, m / m.norm(dim=-1, keepdim=True)

    def local_mesh(self) -> Tuple[np.ndarray, np.ndarray]:
        """``(vertices [V, dim], faces [F, 3])``: the shape's surface (3D) or area (2D) in the collider
        frame, for export (:func:`torchmpm.export.collider_mesh` places it in the world)."""
        raise NotImplementedError(f"{type(self).__name__} does not define local_mesh")

    def __repr__(self) -> str:
        b = "" if self.batch is None else f", batch={self.batch}"
        return f"{type(self).__name__}(dim={self.dim}, friction={self.friction:g}{b})"



# --- the colliders of a step -----------------------------------------------------------------------------------

def as_collider_list(colliders) -> List[Collider]:
    """``None``, one collider or a sequence of them, as a list (validated element types)."""
    if colliders is None:
        return []
    if isinstance(colliders, Collider):
        return [colliders]
    if not isinstance(colliders, (list, tuple)):
        raise TypeError(f"colliders must be a Collider, a list of Colliders or None, got {type(colliders).__name__}")
    for i, c in enumerate(colliders):
        if not isinstance(c, Collider):
            raise TypeError(f"colliders[{i}] must be a torchmpm.colliders.Collider, got {type(c).__name__}")
    return list(colliders)


def check_colliders(colliders, x: torch.Tensor) -> List[Collider]:
    """Checks the colliders of a step on particles ``x`` ``[B, N, dim]``; returns them as a list.

    Each must have x's dim; a batched pose must have x's batch size; pose and
    velocity tensors must have x's dtype and device.
    """
    out = as_collider_list(colliders)
    B, _, dim = x.shape
    for i, c in enumerate(out):
        if c.dim != dim:
            raise ValueError(f"colliders[{i}] ({type(c).__name__}) is {c.dim}D but x is {dim}D")
        if c.batch is not None and c.batch not in (1, B):
            raise ValueError(f"colliders[{i}] ({type(c).__name__}) has a pose batch of {c.batch}; "
                             f"x has batch size {B} (use an unbatched pose, or batch 1 or {B})")
        for f, field in (("t", "position"), ("Q", "rotation"), ("u", "velocity"), ("w", "angular_velocity")):
            t = getattr(c, f)
            if f in c._flexible:
                continue
            if t.dtype != x.dtype:
                raise TypeError(f"colliders[{i}].{field} has dtype {t.dtype} but x has {x.dtype}; pose and "
                                f"velocity tensors must have x's dtype")
            if t.device != x.device:
                raise ValueError(f"colliders[{i}].{field} is on {t.device} but x is on {x.device}")
    return out
