"""Gripper specification (paper Eq. 1: ``G = [P, O, C, A]``) and the bundled presets.

A gripper is data, not a class: one YAML file per hardware model. Cup centres are given in the
gripper frame: origin at the tool centre point (TCP), cups in the gripper's x-y plane (coplanar with
the TCP, the paper's assumption), gripper axis z (``n_g``) pointing out of the grasped surface.

Bundled presets (``multicup/data/grippers``): ``two-cup`` (cups at x = +-25 mm), ``four-cup``
(a 2x2 square of 50 mm pitch) and ``two-cup-wide`` (cups at x = +-35 mm, for fruit-sized objects in
the picking cell), all with 10 mm cup radius. The paper gives no dimensions; these are
typical of compact multi-cup end effectors (see docs/algorithm.md).
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path
from typing import Annotated

import numpy as np
import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from multicup.errors import ConfigError, settings_error

#: Cups closer than this to each other (metres) count as duplicates; cups closer to the TCP sit "at" it.
_MIN_SEPARATION_M = 1e-4
#: Largest allowed distance of a cup centre from the TCP plane (metres).
_PLANE_TOLERANCE_M = 1e-6
#: Range of a cup's radius (metres): from micro cups to the largest bellows cups.
CUP_RADIUS_RANGE_M = (0.0005, 0.1)
#: Farthest a cup centre may lie from the TCP (metres). Beyond it the planner's kernels (and the
#: reach it searches around each point) grow with the cube of the distance; no multi-cup gripper of the
#: kind the paper plans for is that wide.
MAX_CUP_DISTANCE_M = 0.5
#: Largest vacuum pressure difference (pascals): a perfect vacuum against one atmosphere.
MAX_VACUUM_PRESSURE_PA = 101_325.0

#: A number in a gripper file: int or float, never a bool or a string (``true`` is not 1).
Number = Annotated[float, Field(strict=True)]


class GripperBodySpec(BaseModel):
    """Collision geometry and mass of the gripper's body in the picking cell (``body:`` in the YAML).

    The planner never reads it; the simulated cell (:mod:`multicup.cell.gripper_body`) builds the
    floating gripper from it: one cylinder per cup (radius ``cup_radius_m``) from the lip up
    ``cup_length_m``, a plate over all cups ``plate_margin_m`` beyond the outermost cup and
    ``plate_thickness_m`` thick, and a wrist cylinder above the plate (``wrist_radius_m`` x
    ``wrist_length_m``) standing in for the tool flange and the end of the arm, so that reaching deep
    next to a bin wall can collide. Metres and kilograms; frozen, unknown keys are errors.

    (The analytic affordance's ``AnalyticParams.body_length`` is another tool: the single-cup tool of
    the label model recorded with the shipped network weights, not this body.)
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    cup_length_m: Number = 0.02
    plate_thickness_m: Number = 0.01
    plate_margin_m: Number = 0.012
    wrist_radius_m: Number = 0.035
    wrist_length_m: Number = 0.12
    mass_kg: Number = 1.0

    @field_validator("cup_length_m", "plate_thickness_m", "wrist_radius_m", "wrist_length_m", "mass_kg")
    @classmethod
    def _positive(cls, v: float, info) -> float:
        if not np.isfinite(v) or v <= 0:
            raise ValueError(f"{info.field_name} must be > 0, got {v}")
        return v

    @field_validator("plate_margin_m")
    @classmethod
    def _non_negative(cls, v: float) -> float:
        if not np.isfinite(v) or v < 0:
            raise ValueError(f"plate_margin_m must be >= 0, got {v}")
        return v


class FlangeSpec(BaseModel):
    """Where the tool centre point sits on the robot's tool flange (``flange:`` in the YAML).

    The robot's conventions: the flange frame's z points out of the flange, towards the work, and the
    TCP is given in the frame that approaches along +z (:mod:`multicup.robot`). This is the frame a robot
    controller's tool definition uses; the planner's own gripper frame approaches along -z.

    Attributes
    ----------
    tcp_xyz_m : (3,) float, metres, the TCP's position in the flange frame (e.g. ``[0, 0, 0.15]`` for a tool
        150 mm long)
    tcp_rpy_deg : (3,) float, degrees, the +z-approach TCP frame's rotation in the flange frame as roll,
        pitch, yaw about the flange's fixed x, y, z axes: ``R = Rz(yaw) Ry(pitch) Rx(roll)``
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    tcp_xyz_m: tuple[Number, Number, Number] = (0.0, 0.0, 0.0)
    tcp_rpy_deg: tuple[Number, Number, Number] = (0.0, 0.0, 0.0)

    @field_validator("tcp_xyz_m", "tcp_rpy_deg")
    @classmethod
    def _finite(cls, v, info):
        if not all(np.isfinite(x) for x in v):
            raise ValueError(f"{info.field_name} must be finite, got {list(v)}")
        if info.field_name == "tcp_xyz_m" and max(abs(x) for x in v) > 2.0:
            raise ValueError(f"tcp_xyz_m must lie within 2 m of the flange (metres), got {list(v)}")
        return v


class GripperSpec(BaseModel):
    """A vacuum gripper with several identical suction cups.

    Attributes
    ----------
    name : str
    cups_m : (K, 3) list of float, metres
        Cup centres ``C^0`` in the gripper frame; every z must be 0 (cups coplanar with the TCP).
    cup_radius_m : float, metres
        Radius of every cup (all cups identical).
    vacuum_pressure_pa : float, pascals
        Pressure difference a sealed cup holds (used by the simulator).
    body : GripperBodySpec
        The body's geometry and mass in the simulated cell (default: the bundled grippers' values).
    flange : FlangeSpec
        The TCP on the robot's flange (default: at the flange); the plan gives the flange pose from it.
    cup_channels : list of str or None
        The output channel (valve, digital output) that switches each cup, in ``cups_m`` order; the plan
        names the active cups by them.
    yaw_range_deg : (lo, hi) degrees or None
        The wrist's range for the yaw ``a`` of the TCP's ZYX Euler angles (``robot.tcp_mm_euler_zyx_deg``,
        -180 <= lo < hi <= 180). Each grasp is turned by the gripper's symmetry into the equivalent pose
        inside it where one exists, its cups relabelled (:mod:`multicup.robot`); None: no limit.
    description : str
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    name: str = Field(min_length=1)
    cups_m: list[tuple[Number, Number, Number]]
    cup_radius_m: Number
    vacuum_pressure_pa: Number = 60_000.0
    body: GripperBodySpec = GripperBodySpec()
    flange: FlangeSpec = FlangeSpec()
    cup_channels: list[str] | None = None
    yaw_range_deg: tuple[Number, Number] | None = None
    description: str = ""

    @field_validator("yaw_range_deg")
    @classmethod
    def _yaw_range(cls, v):
        if v is not None:
            lo, hi = v
            if not (np.isfinite(lo) and np.isfinite(hi) and -180.0 <= lo < hi <= 180.0):
                raise ValueError(f"yaw_range_deg must be lo, hi degrees with -180 <= lo < hi <= 180, got {list(v)}")
        return v

    @field_validator("cup_radius_m")
    @classmethod
    def _radius_positive(cls, v: float) -> float:
        if not np.isfinite(v) or v <= 0:
            raise ValueError(f"cup_radius_m must be > 0, got {v}")
        lo, hi = CUP_RADIUS_RANGE_M
        if not lo <= v <= hi:
            raise ValueError(f"cup_radius_m must lie in [{lo}, {hi}] m, got {v} (radii are in metres)")
        return v

    @field_validator("vacuum_pressure_pa")
    @classmethod
    def _pressure_positive(cls, v: float) -> float:
        if not np.isfinite(v) or v <= 0 or v > MAX_VACUUM_PRESSURE_PA:
            raise ValueError(f"vacuum_pressure_pa must lie in (0, {MAX_VACUUM_PRESSURE_PA:.0f}] Pa "
                             f"(one atmosphere at most), got {v}")
        return v

    @model_validator(mode="after")
    def _check_cups(self) -> "GripperSpec":
        cups = np.asarray(self.cups_m, dtype=np.float64).reshape(-1, 3)
        if cups.shape[0] < 2:
            raise ValueError(f"a multi-cup gripper needs at least 2 cups, got {cups.shape[0]}")
        if not np.all(np.isfinite(cups)):
            raise ValueError("cups_m has non-finite values")
        off_plane = np.abs(cups[:, 2]) > _PLANE_TOLERANCE_M
        if np.any(off_plane):
            bad = int(np.flatnonzero(off_plane)[0])
            raise ValueError(
                f"cup {bad} is not coplanar with the TCP (z = {cups[bad, 2]} m, must be 0): "
                "the planner assumes the TCP and all cups lie in the gripper's x-y plane"
            )
        d_tcp = np.linalg.norm(cups, axis=1)  # (a cup may sit at the TCP: a line of three, a 3x3 grid)
        dist = np.linalg.norm(cups[:, None] - cups[None], axis=-1)
        i, j = np.nonzero(np.triu(dist < _MIN_SEPARATION_M, k=1))
        if len(i):
            raise ValueError(f"cups {int(i[0])} and {int(j[0])} are duplicates (same centre)")
        far = d_tcp > MAX_CUP_DISTANCE_M
        if np.any(far):
            bad = np.flatnonzero(far)
            raise ValueError(
                f"cups {', '.join(map(str, bad.tolist()))} lie {d_tcp[bad].max():.3g} m from the TCP, more than "
                f"{MAX_CUP_DISTANCE_M} m (cup centres are in metres)")
        overlap = np.triu(dist < 2 * self.cup_radius_m - 1e-9, k=1)
        i, j = np.nonzero(overlap)
        if len(i):
            pairs = ", ".join(f"{int(a)} and {int(b)}" for a, b in zip(i[:3], j[:3], strict=True))
            raise ValueError(
                f"cups {pairs} overlap: centres {dist[i[0], j[0]]:.4g} m apart, less than two cup radii "
                f"({2 * self.cup_radius_m:.4g} m)")
        if self.cup_channels is not None:
            ch = self.cup_channels
            if len(ch) != cups.shape[0]:
                raise ValueError(f"cup_channels names {len(ch)} channels for {cups.shape[0]} cups: one per cup, in cups_m order")
            if any(not c.strip() for c in ch) or len(set(ch)) != len(ch):
                raise ValueError(f"cup_channels must be distinct non-empty names, got {ch}")
        return self

    @property
    def cups(self) -> np.ndarray:
        """(K, 3) float64 cup centres ``C^0`` in the gripper frame, metres."""
        return np.asarray(self.cups_m, dtype=np.float64)

    @property
    def n_cups(self) -> int:
        """``K``."""
        return len(self.cups_m)

    @property
    def cup_distances(self) -> np.ndarray:
        """(K,) float64 distances ``d^0_{c_i}`` of the cup centres from the TCP, metres."""
        return np.linalg.norm(self.cups, axis=1)

    def symmetry_order(self, step_deg: float | None = None) -> int:
        """Largest ``n`` <= 12 such that turning the gripper by ``2 pi / n`` about its axis maps the cup
        set onto itself (and, if ``step_deg`` is given, ``360 / n`` is a multiple of it); 1 if none."""
        cups = self.cups
        for n in range(12, 1, -1):
            if step_deg is not None and abs((360.0 / n) / step_deg - round((360.0 / n) / step_deg)) > 1e-9:
                continue
            a = 2 * np.pi / n
            Rz = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
            turned = cups @ Rz.T
            d = np.linalg.norm(turned[:, None] - cups[None], axis=-1)
            if np.all(d.min(axis=1) < 1e-6):
                return n
        return 1

    def cup_permutations(self) -> list[tuple[float, np.ndarray]]:
        """The turns about the gripper's axis that map the cup set onto itself, with how they relabel it:
        ``(theta_rad, perm)`` for ``theta = 2 pi k / n``, ``k = 0 .. n - 1`` (``n``:
        :meth:`symmetry_order`), where cup ``j`` of the turned gripper sits where cup ``perm[j]`` was:
        ``Rz(theta) @ C_j = C_perm[j]``. The first is ``(0, identity)``."""
        cups, n = self.cups, self.symmetry_order()
        out = []
        for k in range(n):
            a = 2 * np.pi * k / n
            Rz = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
            d = np.linalg.norm((cups @ Rz.T)[:, None] - cups[None], axis=-1)
            out.append((a, np.argmin(d, axis=1)))
        return out

    @property
    def cup_area_m2(self) -> float:
        """Area of one cup's opening, square metres."""
        return float(np.pi * self.cup_radius_m**2)


def bundled_grippers() -> list[str]:
    """Names of the bundled gripper presets."""
    folder = resources.files("multicup") / "data" / "grippers"
    return sorted(p.name[: -len(".yaml")] for p in folder.iterdir() if p.name.endswith(".yaml"))


def load_gripper(name_or_path: str | Path) -> GripperSpec:
    """Load a bundled preset by name (``"two-cup"``, ``"four-cup"``) or a YAML file by path.

    Raises
    ------
    ConfigError
        Unknown preset, unreadable file, invalid YAML, unknown keys or invalid values.
    """
    text: str
    source = str(name_or_path)
    folder = resources.files("multicup") / "data" / "grippers"
    preset = folder / f"{source}.yaml"
    if not str(name_or_path).endswith((".yaml", ".yml")) and preset.is_file():
        text = preset.read_text()
    else:
        path = Path(name_or_path)
        if not path.suffix:
            raise ConfigError(f"unknown gripper {source!r}: bundled presets are {bundled_grippers()}, or give a .yaml file")
        try:
            text = path.read_text(encoding="utf-8")
        except OSError as exc:
            raise ConfigError(f"cannot read gripper file {source}: {exc.strerror or exc}") from None
        except UnicodeDecodeError as exc:
            raise ConfigError(f"gripper file {source} is not UTF-8 text (byte {exc.start}): a YAML file is expected") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ConfigError(f"gripper file {source} is not valid YAML: {str(exc).splitlines()[0]}") from None
    if not isinstance(data, dict):
        raise ConfigError(f"gripper file {source} must hold a mapping, got {type(data).__name__}")
    return gripper_from_dict(data, source=source)


def with_yaw_range(gripper: GripperSpec, yaw_range_deg, source: str = "yaw range") -> GripperSpec:
    """``gripper`` with the wrist's yaw range ``(lo, hi)`` degrees (None: unchanged), validated."""
    if yaw_range_deg is None:
        return gripper
    try:
        lo, hi = (float(x) for x in yaw_range_deg)
    except (TypeError, ValueError):
        raise ConfigError(f"{source} must be two numbers lo, hi (degrees), got {yaw_range_deg!r}") from None
    return gripper_from_dict(gripper.model_dump() | {"yaw_range_deg": (lo, hi)}, source=source)


def gripper_from_dict(data: dict, source: str = "gripper") -> GripperSpec:
    """Validate a mapping as a :class:`GripperSpec`; errors become one-line :class:`ConfigError`."""
    try:
        return GripperSpec.model_validate(data)
    except ValidationError as exc:
        raise settings_error(exc, f"invalid gripper {source}") from None
