"""The one PyBullet world: synthetic bin scenes and the world the picking cell (:mod:`multicup.cell`) runs in.

Modules, from the bottom up (PyBullet is imported only when a client is made):

* :mod:`~multicup.sim.bullet_client` - one ``DIRECT`` client (:class:`~multicup.sim.bullet_client.SimClient`), quiet.
* :mod:`~multicup.sim.world` - physics settings, bins and totes, the in-bin rule, body-id -> label maps.
* :mod:`~multicup.sim.object_specs` - object specs and the scene families (primitives, YCB models).
* :mod:`~multicup.sim.object_sets` - the picking cell's sets (boxes, fruits, daily necessities).
* :mod:`~multicup.sim.bodies` - PyBullet bodies from object specs (the only place objects are created).
* :mod:`~multicup.sim.drop` - start poses above a bin and settling.
* :mod:`~multicup.sim.packing` - packed tote arrangements (box SKUs in flush grids, fruit layers).
* :mod:`~multicup.sim.camera` - camera poses, randomised intrinsics, depth / body-id / RGB rendering.
* :mod:`~multicup.sim.sensor` - the depth sensor model (noise, holes, shadows).
* :mod:`~multicup.sim.scene_gen` - scene settings and layouts, building a scene's world, one seeded scene.
* :mod:`~multicup.sim.dataset` - a seeded, resumable scene dataset (``multicup scenes generate``).
"""
