"""The op wiring: how the compiled kernels (``torchmpm._C``, ``torch.ops.torchmpm``) reach Python.

One module per job:

- :mod:`~torchmpm.ops.build_config`: the extension's sources and compiler flags, and the
  source hash that tells a stale build. setup.py and ``.ci/compile_cuda.sh`` read it by
  path (it imports nothing from torchmpm, so it runs before the package is importable).
- :mod:`~torchmpm.ops.extension`: loads ``torchmpm._C``, refuses a missing or stale one
  and checks its material table and collider layout against the Python side
  (:class:`~torchmpm.ops.extension.ExtensionError`, ``available``, ``require``).
- :mod:`~torchmpm.ops.validate`: the argument checks of a step call, shared by the
  kernel wrapper (:mod:`torchmpm.step`) and the reference (:mod:`torchmpm.reference`).
- :mod:`~torchmpm.ops.viscosity_arg`: the step's Kelvin-Voigt ``viscosity`` argument,
  checked once for both backends.
- :mod:`~torchmpm.ops.field_args`: the step's multi-field arguments (``field``,
  ``field_friction``, ``field_contact_distance``), checked once for both backends, and
  their form for the kernels.
- :mod:`~torchmpm.ops.step_op`: the step op's layout (``FORWARD_INPUTS``,
  :func:`~torchmpm.ops.step_op.check_schema`), fake kernels and autograd registration,
  and ``step_forward``, the library's call of the op.
- :mod:`~torchmpm.ops.actuation_op`: the actuation-stress op with its autograd, and the
  choice between it and the reference.
- :mod:`~torchmpm.ops.body_op`: the free-body pose-update op with its autograd, and the
  choice between it and the reference.
- :mod:`~torchmpm.ops.open_loop_op`: the fused open-loop rollout op as one autograd node
  (when the simulator uses it: :func:`torchmpm.simulator.open_loop.fused_rollout`).

Layering (``tests/test_import_layering.py``): the argument checks and the build config
sit below the reference, which uses them; the extension and op modules sit above the
reference, which never imports them. This ``__init__`` imports nothing, so importing
one module (``torchmpm.ops.validate``) loads no extension.
"""
