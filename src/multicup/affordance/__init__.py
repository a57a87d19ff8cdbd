"""Single-cup suction affordance: grasp quality x approachability per pixel.

Modules
-------
analytic
    The analytic method's entry point (seal, stability, approach clearance, reachable cone). It labels
    synthetic scenes for training and doubles as a network-free backend that runs on any depth image.
params, maps
    Its tunables (``AnalyticParams``) and its result (``AffordanceMaps``, also the network's).
workspace, segmentation, cup_model
    Workspace mask / background and hole filling; the segmentation-free regions; the seal, stability
    and clearance tests of the label model's single-cup reference tool.
seal
    A SuctionNet-style seal score for annotating frames that come without suction labels.
source
    The affordance of an observation by backend name (the network, the analytic method or a file).
network
    SG-U-Net++: a small nested U-Net (U-Net++) that infers the same two maps from depth alone;
    safe weight files and the bundled default model.

The network's training (which reads the synthetic scene format of :mod:`multicup.datasets`) is the
package :mod:`multicup.training`.
"""
