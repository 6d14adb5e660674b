"""Materials: one record per model, and material values that carry their own parameters.

- The models (:mod:`torchmpm.materials.table`): :class:`NeoHookean` (the default),
  :class:`FixedCorotated`, :class:`Linear`, :class:`Fluid`, :class:`Snow`,
  :class:`Sand`, :class:`VonMises`. An instance is a material value,
  ``Sand(friction_angle=30)``, accepted wherever a material is: ``mpm_step``,
  ``Robot`` builders and beds, ``Robot.from_mesh`` / ``from_image``, the command
  line (``--material sand:friction_angle=30``) and ``Simulator``. A model's name
  (``"sand"``) still works where its parameters come as keywords or have defaults.
- The derived tables: :data:`MATERIALS` (names in id order), :data:`PLASTIC`,
  :data:`ELASTIC`, :data:`PARAMS` (each parameter's record), ...
- :mod:`~torchmpm.materials.per_particle`: a material per particle for bodies and
  scenes; :mod:`~torchmpm.materials.step_args`: a step's material arguments, checked.
"""
from .table import (ELASTIC, HENCKY, MATERIAL_IDS, MATERIALS, MODELS, NEEDS_POSITIVE_DET, PARAM_DEFAULTS, PARAMS,
                    PLASTIC, PLASTIC_PARAMS, FixedCorotated, Fluid, Linear, Material, NeoHookean, Param, Sand, Snow,
                    VonMises, material_id, model_of)
from .per_particle import MaterialField
from .values import MaterialLike, as_material, parse_material

__all__ = ["Material", "Param", "NeoHookean", "FixedCorotated", "Linear", "Fluid", "Snow", "Sand", "VonMises",
           "MODELS", "MATERIALS", "MATERIAL_IDS", "PLASTIC", "ELASTIC", "HENCKY", "NEEDS_POSITIVE_DET", "PARAMS",
           "PARAM_DEFAULTS", "PLASTIC_PARAMS", "MaterialField", "MaterialLike", "as_material", "parse_material", "material_id",
           "model_of"]
