"""Triangle-mesh geometry shared by the mesh robots (:mod:`torchmpm.robot.mesh`) and the mesh
obstacles (:class:`torchmpm.colliders.MeshSDF`): the inside test of a lattice (:mod:`.inside`),
repair and caps of open surfaces (:mod:`.solid`), surface samples (:mod:`.surface`), and fitting
into a box (:mod:`.fit`). Imports nothing of torchmpm above it; its modules load trimesh / scipy
only when used.
"""
