"""Hand-made labels: spec validation, rasterisation, draw order, depth refinement, the CLI, and the committed
label files (every ``data/labels/<set>/<name>.yaml`` renders to exactly its committed PNGs)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml
from PIL import Image

from multicup.datasets.frames import read_frames, read_manifest
from multicup.errors import InputError
from multicup.evaluation import labelling as L
from multicup.evaluation import labelset as LS
from multicup.geometry.camera import Intrinsics
from multicup.geometry.planes import robust_plane
from tests.conftest import SHARED_DATA

LABELS = Path(__file__).resolve().parents[2] / "data" / "labels"
H, W = 30, 40
INTR = Intrinsics(fx=50.0, fy=50.0, cx=20.0, cy=15.0, width=W, height=H)


def _scene() -> np.ndarray:
    """A tilted plane about 1 m away with a 2 cm raised square over columns 10..19, rows 10..19."""
    vv, uu = np.indices((H, W))
    depth = 1.0 / (1.0 + 0.05 * (uu - INTR.cx) / INTR.fx + 0.02 * (vv - INTR.cy) / INTR.fy)
    depth[10:20, 10:20] -= 0.02
    return depth.astype(np.float32)


def _spec(**extra) -> dict:
    whole = [[0, 0], [W - 1, 0], [W - 1, H - 1], [0, H - 1]]
    spec = {
        "frame": "synthetic",
        "support": [{"kind": "container", "polygon": whole},
                    {"kind": "support", "polygon": [[2, 2], [37, 2], [37, 27], [2, 27]]}],
        "objects": [{"name": "square", "polygon": [[10, 10], [19, 10], [19, 19], [10, 19]]}],
    }
    spec.update(extra)
    return spec


# --- known answers -------------------------------------------------------------------------------


def test_counts_of_a_square_on_a_plane():
    lab = L.render_labels(L.parse_spec(_spec()), _scene(), INTR)
    assert lab.instances.dtype == np.uint16 and lab.support.dtype == np.uint8
    assert lab.instances.shape == lab.support.shape == (H, W)
    assert int((lab.instances == 1).sum()) == 100
    assert int((lab.support == 1).sum()) == 36 * 26 - 100  # objects win over the support
    assert int((lab.support == 2).sum()) == H * W - 36 * 26
    assert not np.any((lab.instances > 0) & (lab.support > 0))


def test_later_objects_are_drawn_on_top():
    objects = [{"name": "lower", "polygon": [[5, 5], [24, 5], [24, 24], [5, 24]]},
               {"name": "upper", "polygon": [[15, 15], [34, 15], [34, 24], [15, 24]]}]
    lab = L.render_labels(L.parse_spec(_spec(objects=objects)), _scene())
    assert lab.instances[20, 20] == 2 and lab.instances[6, 6] == 1
    assert int((lab.instances == 2).sum()) == 20 * 10
    assert int((lab.instances == 1).sum()) == 20 * 20 - 10 * 10


def test_refinement_removes_support_inside_a_loose_polygon():
    loose = [{"name": "square, drawn loosely", "polygon": [[7, 7], [22, 7], [22, 22], [7, 22]]}]
    spec = L.parse_spec(_spec(objects=loose, refine={"min_height_m": 0.004}))
    plain = L.render_labels(L.parse_spec(_spec(objects=loose)), _scene(), INTR)
    lab = L.render_labels(spec, _scene(), INTR)
    assert int((plain.instances == 1).sum()) == 16 * 16
    assert int((lab.instances == 1).sum()) == 100  # only the raised square is left
    assert lab.refined == 16 * 16 - 100
    assert np.array_equal(lab.instances[10:20, 10:20], np.ones((10, 10), np.uint16))
    assert int((lab.support == 1).sum()) == 36 * 26 - 100  # the freed pixels are support again


def test_refinement_keeps_pixels_without_depth():
    depth = _scene()
    depth[12, 12] = 0.0
    loose = [{"name": "square", "polygon": [[7, 7], [22, 7], [22, 22], [7, 22]]}]
    lab = L.render_labels(L.parse_spec(_spec(objects=loose, refine={"min_height_m": 0.004})), depth, INTR)
    assert lab.instances[12, 12] == 1


def test_fit_plane_ignores_outliers():
    rng = np.random.default_rng(0)
    xy = rng.uniform(-0.2, 0.2, (500, 2))
    z = 1.0 + 0.1 * xy[:, 0] + rng.normal(0, 0.0005, 500)
    z[:60] -= 0.05  # boxes on the plane
    normal, origin = robust_plane(np.column_stack([xy, z]))
    expected = np.array([0.1, 0.0, -1.0]) / np.linalg.norm([0.1, 0.0, -1.0])
    assert np.allclose(normal, expected, atol=0.01)
    assert abs(float(normal @ (np.array([0.0, 0.0, 1.0]) - origin))) < 0.002


def test_overlay_shape_and_tints():
    lab = L.render_labels(L.parse_spec(_spec()), _scene())
    rgb = np.full((H, W, 3), 128, np.uint8)
    ov = LS.render_overlay(rgb, lab, ["square"])
    assert ov.shape == (H, W, 3) and ov.dtype == np.uint8
    assert not np.array_equal(ov[15, 15], rgb[15, 15])
    assert not np.array_equal(ov[0, 0], rgb[0, 0])


# --- bad input -----------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("change", "key"),
    [
        ({"objcts": []}, "objcts"),
        ({"objects": [{"name": "a", "polygon": [[0, 0], [1, 1]]}]}, "objects.0.polygon"),
        ({"objects": [{"name": "a", "polygon": [[0, 0], [1, 1], [2]]}]}, "objects.0.polygon"),
        ({"objects": [{"nmae": "a", "polygon": [[0, 0], [1, 0], [1, 1]]}]}, "objects.0.nmae"),
        ({"support": [{"kind": "floor", "polygon": [[0, 0], [1, 0], [1, 1]]}]}, "support.0.kind"),
        ({"refine": {"min_height_m": -1}}, "refine.min_height_m"),
    ],
)
def test_bad_spec_key_names_the_key(change, key):
    with pytest.raises(InputError, match=rf"key '{key}'"):
        L.parse_spec(_spec(**change))


def test_refine_without_support_or_intrinsics_is_refused():
    spec = L.parse_spec({**_spec(refine={"min_height_m": 0.004}), "support": []})
    with pytest.raises(InputError, match="support"):
        L.render_labels(spec, _scene(), INTR)
    with pytest.raises(InputError, match="intrinsics"):
        L.render_labels(L.parse_spec(_spec(refine={"min_height_m": 0.004})), _scene())


def test_unreadable_files(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("frame: [unclosed\n")
    with pytest.raises(InputError, match="cannot read label spec"):
        L.load_spec(bad)
    with pytest.raises(InputError, match="does not exist"):
        L.load_spec(tmp_path / "missing.yaml")
    (tmp_path / "frames.yaml").write_text("frames: []\n")
    with pytest.raises(InputError, match="key 'frames'"):
        read_manifest(tmp_path)


# --- the set and the CLI -------------------------------------------------------------------------


def _write_set(tmp_path: Path) -> tuple[Path, Path]:
    frames, labels = tmp_path / "frames", tmp_path / "labels"
    frames.mkdir()
    labels.mkdir()
    Image.fromarray(np.round(_scene() * 1000).astype(np.uint16)).save(frames / "f.depth.png")
    (frames / "K.txt").write_text("50 0 20\n0 50 15\n0 0 1\n")
    manifest = {"frames": [{"name": "f", "depth": "f.depth.png", "depth_scale": 0.001, "max_depth_m": 5.0,
                            "intrinsics": "K.txt"}]}
    (labels / "frames.yaml").write_text(yaml.safe_dump(manifest))
    (labels / "f.yaml").write_text(yaml.safe_dump({**_spec(refine={"min_height_m": 0.004}), "frame": "f"}))
    return frames, labels


def test_label_frames_cli_writes_pngs_and_overlays(tmp_path, capsys):
    from multicup.cli import main

    frames, labels = _write_set(tmp_path)
    rc = main(["label-frames", "--labels", str(labels), "--path", str(frames), "--overlays", str(tmp_path / "ov")])
    assert rc == 0
    inst = np.array(Image.open(labels / "f.instances.png"))
    sup = np.array(Image.open(labels / "f.support.png"))
    assert inst.dtype == np.uint16 and int((inst == 1).sum()) == 100
    assert sup.dtype == np.uint8 and set(np.unique(sup)) == {0, 1, 2}
    assert (tmp_path / "ov" / "f.overlay.png").is_file()
    assert "f: 1 objects" in capsys.readouterr().out


def test_label_frames_cli_bad_input_is_one_line(tmp_path, capsys):
    from multicup.cli import main

    frames, labels = _write_set(tmp_path)
    (labels / "f.yaml").write_text("frame: f\nobjects: []\n")
    assert main(["label-frames", "--labels", str(labels), "--path", str(frames)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "key 'objects'" in err


# --- the committed labels ------------------------------------------------------------------------


def _committed() -> list[tuple[str, str]]:
    out = []
    for manifest in sorted(LABELS.glob("*/frames.yaml")):
        for entry in read_manifest(manifest):
            out.append((manifest.parent.name, entry["name"]))
    return out


def test_there_are_committed_labels():
    assert len(_committed()) == 7


@pytest.mark.parametrize(("label_set", "name"), _committed())
def test_committed_labels_render_to_the_committed_pngs(label_set, name):
    frames = SHARED_DATA / label_set
    if not frames.is_dir():
        pytest.skip(f"frames of {label_set} not found at {frames} (set MULTICUP_SHARED_DATA)")
    labels_dir = LABELS / label_set
    frame = next(f for f in read_frames(frames, labels_dir, labels=False) if f.name == name)
    lab = L.render_frame(frame, labels_dir)
    _, inst_path, sup_path = L.label_paths(labels_dir, name)
    inst, sup = L.read_label_png(inst_path), L.read_label_png(sup_path)
    assert inst.dtype == np.uint16 and sup.dtype == np.uint8
    assert np.array_equal(inst, lab.instances), f"{inst_path} is stale: rerun multicup label-frames"
    assert np.array_equal(sup, lab.support), f"{sup_path} is stale: rerun multicup label-frames"
    assert int(inst.max()) == len(L.load_spec(labels_dir / f"{name}.yaml").objects)
