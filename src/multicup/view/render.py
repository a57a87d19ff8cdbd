"""Draw a :class:`multicup.view.scene3d.Scene` with viser (the ``viz`` extra): serve it on a local port,
or write it as one self-contained HTML file (viser's client with the scene embedded; nothing is fetched
from the network when it is opened)."""

from __future__ import annotations

import logging

import numpy as np

from multicup.errors import InputError
from multicup.view.scene3d import Scene

log = logging.getLogger(__name__)


def _viser():
    try:
        import viser
    except ImportError:
        raise InputError("the 3D view needs viser: pip install 'multicup[viz]'") from None
    return viser


def _wxyz(R: np.ndarray) -> np.ndarray:
    """(3, 3) rotation -> quaternion (w, x, y, z), viser's order."""
    from scipy.spatial.transform import Rotation

    x, y, z, w = Rotation.from_matrix(np.asarray(R, float)).as_quat()
    return np.array([w, x, y, z])


def draw(scene: Scene, server) -> None:
    """Add every part of ``scene`` to a viser server's scene (z up, the start view on the grasp)."""
    s = server.scene
    s.set_up_direction("+z")
    for p in scene.points:
        s.add_point_cloud(p.name, p.positions, p.colors, point_size=float(p.point_size), point_shape="rounded",
                          precision="float32")
    for c in scene.cups:
        s.add_mesh_simple(c.name, c.vertices, c.faces, color=tuple(int(v) for v in c.color),
                          opacity=None if c.opacity >= 1 else float(c.opacity), side="double")
    for f in scene.frames:
        s.add_frame(f.name, axes_length=float(f.axes_length), axes_radius=float(f.axes_length) / 20,
                    wxyz=_wxyz(f.rotation), position=np.asarray(f.position, float))
    for ln in scene.lines:
        s.add_line_segments(ln.name, ln.segments, tuple(int(v) for v in ln.color), thickness=float(ln.thickness))
    for lb in scene.labels:
        s.add_label(lb.name, lb.text, position=np.asarray(lb.position, float), font_screen_scale=0.8)
    server.initial_camera.position = tuple(float(v) for v in scene.camera_position)
    server.initial_camera.look_at = tuple(float(v) for v in scene.look_at)
    server.initial_camera.up = (0.0, 0.0, 1.0)


def _server(host: str, port: int):
    viser = _viser()
    try:
        return viser.ViserServer(host=host, port=port, label="multicup view", verbose=False)
    except OSError as exc:
        raise InputError(f"cannot serve the view on {host}:{port}: {exc.strerror or exc}") from None


def scene_html(scene: Scene) -> str:
    """One self-contained HTML document of ``scene`` (viser's client, the scene embedded in it).

    A viser server is started on a free loopback port only to build the document, then stopped.
    """
    import contextlib
    import io

    # viser prints a banner with the server's address and a line when it stops; neither applies to a file
    with contextlib.redirect_stdout(io.StringIO()):
        server = _server("127.0.0.1", 0)
        try:
            draw(scene, server)
            return server.scene.as_html()
        finally:
            server.stop()


def serve(scene: Scene, host: str = "127.0.0.1", port: int = 8080):
    """Start a viser server on ``host:port`` showing ``scene``; returns the server (call ``stop()``).

    The page is at ``http://HOST:PORT``; the caller keeps the process alive while it is looked at.
    """
    server = _server(host, port)
    draw(scene, server)
    return server
