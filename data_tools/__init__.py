"""silmocap.data_tools: sessions with ground truth, and synthetic data for tests and benchmarks.

Modules (import them directly; this package imports nothing heavy):

- ``kinematics``: forward kinematics of the paper's body model, random poses;
- ``synthetic``: synthetic rigs and exact observations (no images);
- ``bodies``: random subjects (a :class:`solver.body.Body` and a look);
- ``figure``: the person-shaped mesh driven by the model's kinematics;
- ``scenarios``: named, seeded motions (``twisted`` ... ``walk``, ``mixed``);
- ``rigs``: camera rigs fitted to see the whole subject;
- ``room``: the procedural room, its textures and light;
- ``raycast``: ray-cast images, masks and shadows (open3d);
- ``session_render``: the rendered session folder (``silmocap render``).
"""
