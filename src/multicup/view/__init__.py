"""Pictures of plans. :mod:`multicup.view.pictures` draws the 2D overlays (``plan.png``, affordance
images). The 3D view: :mod:`multicup.view.scene3d` builds the scene as plain data (points, cups, axes,
frames, frustum lines, labels) from a plan document and its observation, with no viewer;
:mod:`multicup.view.render` draws that scene with viser (the ``viz`` extra), served locally or written
as one self-contained HTML file."""
