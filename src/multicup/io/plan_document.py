"""Plans out: the ``plan.json`` document, its one writer, its one reader and its JSON Schema.

The document (format ``multicup-plan/1``) is what ``multicup plan`` and ``demo`` write and what
``multicup serve`` replies to a ``plan`` request: :meth:`multicup.types.Plan.to_dict` (mode, frame,
``T_world_camera``, gripper, best grasp, alternatives, counts, timings, surroundings), each grasp with its
``robot`` object (:mod:`multicup.robot`), the caller's extra keys (``inputs``, ``affordance_source``,
``plan_png_sha256``; the service's ``frame_id``, ``active_cups_bitmask``, ``affordance_ms``,
``service_ms``) and ``objects`` last. World frame, metres, radians inside the poses' matrices; the
``robot`` fields as :mod:`multicup.robot` says. The schema ships as
``multicup/data/schema/plan.schema.json`` (``multicup plan --schema`` prints it; ``docs/inputs.md``).
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from functools import cache
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from multicup.errors import ConfigError, InputError
from multicup.gripper import GripperSpec, load_gripper
from multicup.outputs import bytes_writer, json_writer, write_output_set
from multicup.robot import robot_fields_of
from multicup.types import Plan

#: The document's format and version; a reader refuses any other.
PLAN_FORMAT = "multicup-plan/1"
#: The files of one plan output set, in the order they are renamed into place (``plan.json`` last).
PLAN_FILES = ("plan.png", "plan.json")


def plan_document(plan: Plan, gripper: GripperSpec, extra: dict | None = None) -> dict:
    """The ``plan.json`` document of ``plan`` (module docstring): ``format`` first, the plan, each grasp's
    ``robot`` object (from ``gripper``), ``extra``'s keys, ``objects`` last."""
    data = {"format": PLAN_FORMAT} | plan.to_dict()
    objects = data.pop("objects")
    grasps = ([plan.best] if plan.best is not None else []) + list(plan.alternatives)
    dicts = ([data["best"]] if plan.best is not None else []) + data["alternatives"]
    for d, r in zip(dicts, robot_fields_of(grasps, gripper), strict=True):
        d["robot"] = r
    if extra:
        data.update(extra)
    data["objects"] = objects
    return data


@cache
def _schema_text() -> str:
    return resources.files("multicup").joinpath("data/schema/plan.schema.json").read_text(encoding="utf-8")


def plan_schema() -> dict:
    """The JSON Schema (draft 2020-12) of the document, as shipped in the package."""
    return json.loads(_schema_text())


def schema_errors(doc: Any, limit: int = 5) -> list[str]:
    """Where ``doc`` breaks the schema: up to ``limit`` lines ``path: message`` (empty: valid).

    Raises
    ------
    ConfigError
        Without the ``jsonschema`` package (``pip install jsonschema``; the ``dev`` extra has it).
    """
    try:
        import jsonschema
    except ImportError:
        raise ConfigError("checking a plan document needs jsonschema: pip install jsonschema") from None
    from jsonschema.exceptions import best_match

    validator = jsonschema.Draft202012Validator(plan_schema())
    # (an error under "oneOf: grasp or null" names its deepest cause, not the whole grasp)
    errors = [best_match([e]) for e in validator.iter_errors(doc)]
    errors.sort(key=lambda e: list(map(str, e.absolute_path)))
    return [f"{'/'.join(map(str, e.absolute_path)) or '(top)'}: {e.message}"[:300] for e in errors[:limit]]


@dataclass(frozen=True)
class PlanDocument:
    """A ``plan.json`` document as read (:meth:`read`, :meth:`checked`; :func:`plan_document` makes one);
    ``data`` is the JSON object.

    The reader checks what every consumer relies on (the format, ``mode``, ``best``, ``alternatives``,
    ``gripper``, ``T_world_camera`` a 4x4 of numbers); :func:`schema_errors` checks everything.
    """

    data: dict[str, Any]

    @classmethod
    def read(cls, path: str | Path) -> PlanDocument:
        """Read ``path`` (a ``plan.json``, or a folder holding one).

        Documents written before the format key existed (no ``format``) are read as ``multicup-plan/1``.

        Raises
        ------
        InputError
            For a missing or unreadable file, or one that is not a plan document of this format.
        """
        p = Path(path)
        if p.is_dir():
            p = p / "plan.json"
            if not p.is_file():
                raise InputError(f"{p.parent} has no plan.json (write one with multicup plan --out {p.parent})")
        elif not p.is_file():
            raise InputError(f"plan not found: {p}")
        try:
            data = json.loads(p.read_text(encoding="utf-8"))
        except (ValueError, OSError) as exc:
            raise InputError(f"cannot read {p}: {exc}") from None
        return cls.checked(data, str(p))

    @classmethod
    def checked(cls, data: Any, what: str = "plan document") -> PlanDocument:
        """``data`` as a document, after the reader's checks (class docstring)."""
        if not isinstance(data, dict) or "mode" not in data:
            raise InputError(f"{what} is not a multicup plan document (no 'mode')")
        fmt = data.get("format", PLAN_FORMAT)
        if fmt != PLAN_FORMAT:
            raise InputError(f"{what} has format {fmt!r}; this multicup reads {PLAN_FORMAT!r}")
        if data["mode"] not in ("multi", "single", "none"):
            raise InputError(f"{what}: mode must be 'multi', 'single' or 'none', got {data['mode']!r}")
        if not (data.get("best") is None or isinstance(data.get("best"), dict)) \
                or not isinstance(data.get("alternatives", []), list):
            raise InputError(f"{what}: best must be a grasp object or null and alternatives a list")
        if data.get("T_world_camera") is not None and not _finite(data["T_world_camera"], (4, 4)):
            raise InputError(f"{what}: T_world_camera must be a 4x4 of finite numbers")
        grasps = ([("best", data["best"])] if data.get("best") else []) + [
            (f"alternatives[{k}]", g) for k, g in enumerate(data.get("alternatives", []))]
        for name, g in grasps:
            if not isinstance(g, dict):
                raise InputError(f"{what}: {name} must be a grasp object")
            for key, shape in (("position", (3,)), ("rotation", (3, 3))):
                if key in g and not _finite(g[key], shape):
                    raise InputError(f"{what}: {name}.{key} must be {'x'.join(map(str, shape))} finite numbers, "
                                     f"got {str(g[key])[:60]}")
        return cls(data)

    @property
    def mode(self) -> str:
        return self.data["mode"]

    @property
    def inputs(self) -> dict | None:
        """The ``inputs`` entry (what was read to make the plan), or None."""
        v = self.data.get("inputs")
        return v if isinstance(v, dict) else None

    def to_json(self) -> str:
        """The document as ``plan.json`` holds it (indented, one trailing newline)."""
        return json.dumps(self.data, indent=2) + "\n"


def _finite(value: Any, shape: tuple[int, ...]) -> bool:
    """``value`` is an array of ``shape`` of finite numbers."""
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        return False
    return arr.shape == shape and bool(np.isfinite(arr).all())


def plan_output_files(out: Path, plan: Plan, affordance: np.ndarray, intrinsics, background=None, *,
                      extra: dict | None = None, show_objects: bool = False,
                      gripper: GripperSpec | None = None) -> dict:
    """The writers of ``plan.png`` and ``plan.json`` for :func:`multicup.outputs.write_output_set`.

    ``gripper`` gives the robot conventions (default: the bundled preset the plan names); with
    ``show_objects`` the picture outlines the object map; ``background`` (H, W) is drawn under it (the
    colour image or the depth). ``plan.json`` records the SHA-256 of its ``plan.png``
    (``plan_png_sha256``), so that a reader can tell a picture of another run.
    """
    from multicup.view.pictures import plan_figure_png

    gripper = gripper if gripper is not None else load_gripper(plan.gripper)
    png = plan_figure_png(plan, affordance, intrinsics, background, show_objects=show_objects)
    data = plan_document(plan, gripper, {"plan_png_sha256": hashlib.sha256(png).hexdigest()} | (extra or {}))
    return {out / "plan.png": bytes_writer(png), out / "plan.json": json_writer(data)}


def write_plan_outputs(out: Path, plan: Plan, affordance: np.ndarray, intrinsics, background=None, *,
                       extra: dict | None = None, show_objects: bool = False,
                       gripper: GripperSpec | None = None) -> None:
    """Write ``plan.json`` and ``plan.png`` into ``out`` as one set (both to temporary names, then renamed:
    a failure leaves the earlier pair untouched)."""
    write_output_set(plan_output_files(out, plan, affordance, intrinsics, background, extra=extra,
                                       show_objects=show_objects, gripper=gripper))
