"""Rigid colliders acting on the grid (docs/physics.md, "Colliders").

Each collider is a shape placed by a rigid pose (translation ``t`` ``[dim]``,
rotation ``Q`` ``[dim, dim]``; a point ``x`` has frame coordinates
``y = Q^T (x - t)``), with a linear velocity ``u`` ``[dim]``, an angular
velocity ``w`` (a scalar in 2D, ``[3]`` in 3D) and a friction coefficient
(``0`` frictionless, ``c > 0``, ``float("inf")`` sticky). Pose and velocity may
be tensors with ``requires_grad`` and may carry a leading batch dimension
``[B, ...]`` (one pose per batch element); the step gives them gradients.

Shapes (:data:`SHAPES`): :class:`HalfSpace`, :class:`Sphere` (a disc in 2D),
:class:`Box`, :class:`Capsule`, :class:`HeightField` (terrain; builders in
:mod:`torchmpm.colliders.terrain`), :class:`SDFGrid` (a sampled signed distance)
and :class:`MeshSDF` (an SDF grid around a triangle mesh, a closed one or a scan
with holes). How colliders move over a rollout: :mod:`torchmpm.colliders.motion`.

Modules: :mod:`.rotations`, :mod:`.base` (:class:`Collider`: pose and velocity),
:mod:`.shapes` (each shape's kernel kind, packed fields, reference signed distance
and export mesh), :mod:`.packing` (the kernels' layout, :func:`pack_colliders`),
:mod:`.motion`, :mod:`.terrain`, :mod:`.mesh_sdf`.
"""
from .base import Collider, as_collider_list, check_colliders
from .packing import (FIELD_FRICTION, FIELD_KIND, FIELD_Q, FIELD_SHAPE, FIELD_T, FIELD_U, FIELD_W, KIND_IDS,
                      PACKED_STRIDE, ROW_FIELDS, SHAPE_FIELDS, PackedColliders, pack_colliders)
from .rotations import TensorLike, axis_angle_to_matrix, quaternion_to_matrix, rotation_2d
from .shapes import SHAPES, Box, Capsule, HalfSpace, HeightField, MeshSDF, SDFGrid, Sphere
from . import motion, terrain  # noqa: E402 (submodules, after the shapes they build on)

__all__ = ["Collider", "HalfSpace", "Sphere", "Box", "Capsule", "HeightField", "SDFGrid", "MeshSDF", "SHAPES",
           "rotation_2d", "axis_angle_to_matrix", "quaternion_to_matrix", "as_collider_list", "check_colliders",
           "pack_colliders", "PackedColliders", "KIND_IDS", "PACKED_STRIDE", "ROW_FIELDS", "SHAPE_FIELDS", "FIELD_KIND",
           "FIELD_FRICTION", "FIELD_T", "FIELD_Q", "FIELD_U", "FIELD_W", "FIELD_SHAPE", "TensorLike"]
