"""One PyBullet ``DIRECT`` physics client per world, with PyBullet's C-level chatter silenced.

PyBullet is an optional dependency (the ``sim`` extra): :func:`import_pybullet` imports it on demand
with an :class:`ImportError` that names the extra. Every PyBullet call in :mod:`multicup.sim` and
:mod:`multicup.cell` passes the client's ``id`` (``physicsClientId``); there is no global client.
"""

from __future__ import annotations

import contextlib
import ctypes
import importlib.util
import logging
import os
import sys
import tempfile
from pathlib import Path
from typing import Iterator, Literal

logger = logging.getLogger(__name__)


def import_pybullet():
    """Import PyBullet (an optional dependency) without its banner on stdout."""
    try:
        with _c_stdout_silenced():
            import pybullet
    except ImportError as exc:
        raise ImportError("multicup.sim needs PyBullet: pip install multicup[sim]") from exc
    return pybullet


@contextlib.contextmanager
def _c_stdout_silenced() -> Iterator[None]:
    """Send C-level stdout and stderr (PyBullet's printf chatter) to /dev/null for the block.

    Only the file descriptors 1 and 2 of this process are redirected, and only while PyBullet runs;
    Python exceptions still propagate normally.
    """
    try:
        sys.stdout.flush()
        sys.stderr.flush()
        saved = [os.dup(1), os.dup(2)]
    except (OSError, ValueError, AttributeError):
        yield
        return
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, 1)
    os.dup2(devnull, 2)
    try:
        yield
    finally:
        with contextlib.suppress(Exception):
            ctypes.CDLL(None).fflush(None)
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        for fd in (*saved, devnull):
            os.close(fd)


class SimClient:
    """One PyBullet ``DIRECT`` physics client; a context manager that always disconnects.

    Parameters
    ----------
    renderer : {"tiny", "egl"}, keyword-only
        ``egl`` tries the EGL renderer plugin (loaded before any body) and silently falls back to
        TinyRenderer if it cannot load; :attr:`renderer` says which one is in use.
    quiet : bool, keyword-only
        Silence PyBullet's C-level stdout messages during client calls made through :meth:`silenced`.
    """

    def __init__(self, *, renderer: Literal["tiny", "egl"] = "tiny", quiet: bool = True) -> None:
        self.p = import_pybullet()
        self.quiet = quiet
        with self.silenced():
            self.id: int = self.p.connect(self.p.DIRECT)
        if self.id < 0:
            raise RuntimeError("pybullet.connect(DIRECT) failed")
        self.renderer: str = "tiny"
        self._plugin = -1
        self._tmp: tempfile.TemporaryDirectory | None = None
        self._n_mesh_files = 0
        if renderer == "egl":
            self._load_egl()

    def _load_egl(self) -> None:
        try:
            spec = importlib.util.find_spec("eglRenderer")
            if spec is None or not spec.origin:
                return
            with self.silenced():
                plugin = self.p.loadPlugin(spec.origin, "_eglRendererPlugin", physicsClientId=self.id)
        except Exception:  # any failure: fall back to TinyRenderer
            logger.debug("EGL renderer plugin did not load; using TinyRenderer", exc_info=True)
            return
        if plugin >= 0:
            self._plugin = plugin
            self.renderer = "egl"

    def mesh_file(self, text: str) -> str:
        """Write OBJ text to a new file in this client's temporary folder; returns its path.

        The EGL renderer cannot draw meshes passed as vertex lists, so visual meshes go through files.
        The folder is deleted by :meth:`close`.
        """
        if self._tmp is None:
            self._tmp = tempfile.TemporaryDirectory(prefix="multicup-sim-")
        self._n_mesh_files += 1
        path = Path(self._tmp.name) / f"mesh_{self._n_mesh_files:04d}.obj"
        path.write_text(text, encoding="utf-8")
        return str(path)

    def silenced(self):
        """Context manager that hides PyBullet's stdout chatter when ``quiet``."""
        return _c_stdout_silenced() if self.quiet else contextlib.nullcontext()

    @property
    def render_flag(self) -> int:
        """The ``renderer`` argument for ``getCameraImage``."""
        return self.p.ER_BULLET_HARDWARE_OPENGL if self.renderer == "egl" else self.p.ER_TINY_RENDERER

    def close(self) -> None:
        """Unload the plugin and disconnect (idempotent)."""
        if self.id < 0:
            return
        with self.silenced():
            try:
                if self._plugin >= 0:
                    self.p.unloadPlugin(self._plugin, physicsClientId=self.id)
            finally:
                self.p.disconnect(physicsClientId=self.id)
                self.id = -1
                if self._tmp is not None:
                    self._tmp.cleanup()
                    self._tmp = None

    def __enter__(self) -> "SimClient":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
