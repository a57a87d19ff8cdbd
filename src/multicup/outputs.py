"""Atomic output files: a reader never sees a half-written file, and a failed run leaves what was there.

Files are written to a temporary name in the destination folder and renamed into place
(``os.replace`` is atomic on POSIX within one file system). Several files go in as one set
(:func:`write_output_set`). Record files of long runs are JSON lines, appended and synced one record at
a time (:func:`append_jsonl`), read back skipping a line a crash cut off (:func:`read_jsonl`) and
repaired before a resumed run appends again (:func:`repair_jsonl`). Run folders are locked while a run
writes into them (:func:`run_lock`). Reports are Markdown (:func:`markdown_table`).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import os
import tempfile
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator, Mapping, Sequence

log = logging.getLogger(__name__)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically; create parent folders. Returns the path."""
    return atomic_write_with(path, bytes_writer(data))


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    """Write UTF-8 ``text`` to ``path`` atomically."""
    return atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_json(path: str | os.PathLike, obj: Any) -> Path:
    """Write ``obj`` as indented JSON to ``path`` atomically."""
    return atomic_write_with(path, json_writer(obj))


def atomic_write_with(path: str | os.PathLike, writer: Callable[[Any], Any]) -> Path:
    """Call ``writer(binary_file)`` on a temporary file next to ``path``, then rename it into place."""
    path = Path(path)
    staged: list[str] = []
    try:
        _stage(path, writer, staged)
        os.replace(staged[0], path)
    except BaseException:
        _unlink_all(staged)
        raise
    return path


def _stage(dest: Path, writer: Callable[[Any], Any], staged: list[str]) -> None:
    """Write ``writer(binary_file)`` to a new temporary file beside ``dest`` (created folders included),
    synced to disk; its name is appended to ``staged`` as soon as it exists."""
    dest.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{dest.name}.", suffix=".tmp", dir=dest.parent)
    staged.append(tmp)
    os.fchmod(fd, 0o666 & ~_umask())  # mkstemp makes 0600; give the file the usual permissions
    with os.fdopen(fd, "wb") as f:
        writer(f)
        f.flush()
        os.fsync(f.fileno())


def _unlink_all(paths: Sequence[str]) -> None:
    for tmp in paths:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass


# --- output paths checked before any work, and output sets committed together ----------------------

#: Where no output may go: the kernel's virtual file systems (writes there fail late or do odd things).
_VIRTUAL_ROOTS = (Path("/proc"), Path("/sys"), Path("/dev"))


def _refuse(message: str) -> None:
    from multicup.errors import OutputError

    raise OutputError(message)


def _under_virtual(path: Path) -> Path | None:
    resolved = path.resolve()
    for root in _VIRTUAL_ROOTS:
        if resolved == root or root in resolved.parents:
            return root
    return None


def _check_creatable(folder: Path, what: str, shown: Path) -> None:
    """``folder`` exists as a writable folder, or its nearest existing ancestor is one (nothing is created)."""
    p = folder
    while not p.exists() and p.parent != p:
        p = p.parent
    if not p.is_dir():
        _refuse(f"{what} {shown}: {p} is a file, not a folder")
    if not os.access(p, os.W_OK | os.X_OK):
        _refuse(f"{what} {shown}: no permission to write in {p}")


def check_output_folder(folder: str | os.PathLike, names: Sequence[str] = (), *, what: str = "--out",
                        folders: Sequence[str] = ()) -> Path:
    """Check, before any work, that output files ``names`` can be written into ``folder``.

    Refuses an empty path, a path that is a file, a folder under ``/proc``, ``/sys`` or ``/dev``, a folder
    whose parent is a file, one that cannot be written, and a ``names`` entry that exists as a folder.
    Nothing is created or written.

    Parameters
    ----------
    folder : path of the output folder
    names : file names the run will write into it
    what : how the messages name the path (the CLI option)
    folders : sub-folder names the run will write into (each must not exist as a file)

    Returns
    -------
    Path of the folder.

    Raises
    ------
    multicup.errors.OutputError
        One line naming the path and the problem.

    Examples
    --------
    >>> check_output_folder("")
    Traceback (most recent call last):
    ...
    multicup.errors.OutputError: --out must not be empty
    """
    if str(folder).strip() == "":
        _refuse(f"{what} must not be empty")
    p = Path(folder).expanduser()
    root = _under_virtual(p)
    if root is not None:
        _refuse(f"{what} {p} lies under {root}, a virtual file system: choose a real folder")
    if p.exists() and not p.is_dir():
        _refuse(f"{what} must be a folder, got a file: {p}")
    for name in names:
        if (p / name).is_dir():
            _refuse(f"{what} {p}: {name} there is a folder; remove it or choose another folder")
    for name in folders:
        if (p / name).exists() and not (p / name).is_dir():
            _refuse(f"{what} {p}: {name} there is a file, not a folder; remove it or choose another folder")
    _check_creatable(p, what, p)
    return p


def check_output_file(path: str | os.PathLike, suffixes: Sequence[str] | None, *, what: str = "--out") -> Path:
    """Check, before any work, that the output file ``path`` (one of ``suffixes``) can be written.

    Refuses an empty path, another suffix than ``suffixes`` (``--out x.jpg`` for a PNG writer; None: any
    suffix), an existing folder, a path
    under ``/proc``, ``/sys`` or ``/dev``, and a parent that is a file or cannot be written. Nothing is
    created or written.

    Examples
    --------
    >>> check_output_file("aff.jpg", (".png",))
    Traceback (most recent call last):
    ...
    multicup.errors.OutputError: --out aff.jpg must end with .png (the file is written in that format)
    """
    if str(path).strip() == "":
        _refuse(f"{what} must not be empty")
    p = Path(path).expanduser()
    if suffixes is not None and p.suffix.lower() not in tuple(s.lower() for s in suffixes):
        _refuse(f"{what} {p} must end with {' or '.join(suffixes)} (the file is written in that format)")
    root = _under_virtual(p)
    if root is not None:
        _refuse(f"{what} {p} lies under {root}, a virtual file system: choose a real folder")
    if p.is_dir():
        _refuse(f"{what} {p} is a folder, not a file")
    _check_creatable(p.parent, what, p)
    return p


def write_output_set(files: Mapping[str | os.PathLike, Callable[[Any], Any]]) -> list[Path]:
    """Write several files as one set: every file to a temporary name beside it first, then all renamed.

    A failure while writing (a full disk, an exception in a writer, Ctrl-C) removes the temporaries and
    leaves every file of the previous set as it was; only the renames, each atomic, come after the last
    byte is written and synced.

    Parameters
    ----------
    files : mapping of destination path -> ``writer(binary_file)``; written in this order, renamed in
        this order (put the file that marks a set complete, e.g. ``plan.json``, last)

    Returns
    -------
    The destination paths.

    Raises
    ------
    multicup.errors.OutputError
        A file could not be written or renamed (the message names it and the system's reason).
    """
    staged: list[str] = []
    dests: list[Path] = []
    dest = Path()
    try:
        for dest, writer in files.items():
            dest = Path(dest)
            _stage(dest, writer, staged)
            dests.append(dest)
        for tmp, dest in zip(staged, dests, strict=True):
            os.replace(tmp, dest)
    except BaseException as exc:
        _unlink_all(staged)
        if isinstance(exc, OSError):
            _refuse(f"cannot write {dest}: {exc.strerror or exc}")
        raise
    return dests


def file_sha256(path: str | os.PathLike) -> str:
    """Hex SHA-256 of a file's bytes (what a record keeps to tell a changed input or a foreign output)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def bytes_writer(data: bytes) -> Callable[[Any], Any]:
    """A :func:`write_output_set` writer of fixed bytes."""
    return lambda f: f.write(data)


def json_writer(obj: Any) -> Callable[[Any], Any]:
    """A :func:`write_output_set` writer of ``obj`` as indented JSON (the form of :func:`atomic_write_json`)."""
    data = (json.dumps(obj, indent=2) + "\n").encode("utf-8")
    return lambda f: f.write(data)


def markdown_table(header: Sequence[str], rows: Iterable[Sequence[Any]]) -> list[str]:
    """The lines of a Markdown table: ``| a | b |``, ``| --- | --- |``, then one line per row (cells as
    ``str``; a cell may hold several cells already joined with ``" | "``)."""
    return (["| " + " | ".join(header) + " |", "| " + " | ".join("---" for _ in header) + " |"]
            + ["| " + " | ".join(str(c) for c in row) + " |" for row in rows])


# --- resumable run folders: one writer at a time, no stale temporaries ------------------------------------

#: The lock file of a run folder (held while a run writes into it).
LOCK_NAME = ".multicup.lock"


@contextlib.contextmanager
def run_lock(folder: str | os.PathLike, what: str = "run") -> Iterator[Path]:
    """Hold an exclusive lock on ``folder`` (created if needed) while a resumable run writes into it.

    A second run into the same folder, in this or another process, fails at once with a one-line
    :class:`multicup.errors.OutputError` instead of appending to the same records. The lock is an
    ``flock`` on ``folder/.multicup.lock``: the system releases it when the process ends, however it ends
    (a SIGKILL leaves no stale lock).

    Yields
    ------
    The folder's path.
    """
    import fcntl

    p = Path(folder)
    p.mkdir(parents=True, exist_ok=True)
    fd = os.open(p / LOCK_NAME, os.O_RDWR | os.O_CREAT, 0o666 & ~_umask())
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            _refuse(f"another {what} is writing into {p} (it holds {p / LOCK_NAME}); wait for it or use another folder")
        yield p
    finally:
        os.close(fd)  # closing the descriptor releases the lock


def remove_stale_temporaries(folder: str | os.PathLike) -> list[Path]:
    """Remove the temporaries that writers killed mid-write left in ``folder`` (not recursive).

    They are the hidden ``.NAME.XXXX.tmp`` files of :func:`atomic_write_with` and :func:`write_output_set`
    and ``NAME.tmp`` files. Call it only while holding :func:`run_lock` (no writer is active then).

    Returns
    -------
    The paths removed.
    """
    p = Path(folder)
    removed = []
    if not p.is_dir():
        return removed
    for f in p.iterdir():
        if f.name.endswith(".tmp") and f.is_file():
            try:
                f.unlink()
                removed.append(f)
            except FileNotFoundError:
                pass
    return sorted(removed)


# --- crash-safe record files: one JSON object per line, appended and synced ------------------------------

def append_jsonl(path: str | Path, record: dict) -> None:
    """Append one JSON line and flush it to disk (so an interrupted run loses at most that line).

    A file whose last line was cut off (no final newline: what a crash mid-append leaves) gets a newline
    first, so the new record is never glued to the torn one; :func:`repair_jsonl` removes the torn line on
    resume."""
    line = json.dumps(record, sort_keys=True) + "\n"
    with open(path, "a+b") as f:
        if f.tell() > 0:
            f.seek(-1, os.SEEK_END)
            if f.read(1) != b"\n":
                line = "\n" + line
        f.seek(0, os.SEEK_END)
        f.write(line.encode("utf-8"))
        f.flush()
        os.fsync(f.fileno())


def read_jsonl(path: str | Path) -> list[dict]:
    """All complete JSON lines of a file ([] if it does not exist); a cut-off or garbled line is skipped."""
    return _parse_jsonl(path)[0]


def _parse_jsonl(path: str | Path) -> tuple[list[dict], int]:
    """(records, number of lines that are not a JSON object)."""
    path = Path(path)
    if not path.exists():
        return [], 0
    out, bad = [], 0
    with open(path, encoding="utf-8", errors="replace") as f:
        for line in f:
            line = line.strip()
            if not line:
                continue
            try:
                rec = json.loads(line)
            except json.JSONDecodeError:
                bad += 1
                continue
            if isinstance(rec, dict):
                out.append(rec)
            else:
                bad += 1
    return out, bad


def repair_jsonl(path: str | Path) -> int:
    """Drop the lines of a JSONL record file that are not whole JSON objects (a torn last line after a
    crash mid-append, or garbage), rewriting it atomically with a warning; returns how many were dropped.

    Run it before appending to a file again (:func:`multicup.cell.run_folder.prepare_resume` does), so a torn line is never glued
    to the next record.
    """
    path = Path(path)
    records, bad = _parse_jsonl(path)
    torn_tail = path.exists() and path.stat().st_size > 0 and not path.read_bytes().endswith(b"\n")
    if bad or torn_tail:
        atomic_write_text(path, "".join(json.dumps(r, sort_keys=True) + "\n" for r in records))
        if bad:
            log.warning("%s: dropped %d cut-off or unreadable line(s) (a crash mid-append); "
                        "their records are made again", path, bad)
    return bad
