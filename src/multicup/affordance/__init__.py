"""Single-cup suction affordance: grasp quality x approachability per pixel.

Modules
-------
analytic
    The analytic method (seal, stability, approach clearance, reachable cone). It labels synthetic
    scenes for training and doubles as a network-free backend that runs on any depth image.
network
    SG-U-Net++: a small nested U-Net (U-Net++) that infers the same two maps from depth alone;
    safe weight files and the bundled default model.
training
    Dataset over synthetic scene folders, cached analytic labels, the training loop and its metrics.
"""
