"""The seeded, resumable scene dataset (:func:`multicup.sim.dataset.generate_dataset`): resume, workers,
bad arguments."""

from __future__ import annotations

import pytest

from multicup.datasets.synthetic import scene_paths
from multicup.errors import InputError

pytest.importorskip("pybullet", reason="needs pybullet (pip install multicup[sim])")

from multicup.sim.dataset import generate_dataset  # noqa: E402
from multicup.sim.scene_gen import SceneConfig  # noqa: E402


def _small_config() -> SceneConfig:
    return SceneConfig(width=96, height=72, n_objects=(2, 4))


def test_resume_regenerates_only_the_missing_scene(tmp_path):
    cfg = _small_config()
    first = generate_dataset(tmp_path, 3, 9, cfg)
    assert first.generated == [0, 1, 2] and first.skipped == 0
    originals = {p.name: p.read_bytes() for p in sorted(tmp_path.glob("scene_*"))}
    mtimes = {p.name: p.stat().st_mtime_ns for p in tmp_path.glob("scene_*")}
    scene_paths(tmp_path, 1)[1].unlink()  # as if killed between the npz and the json of scene 1
    again = generate_dataset(tmp_path, 3, 9, cfg)
    assert again.generated == [1] and again.skipped == 2
    for p in sorted(tmp_path.glob("scene_*")):
        assert p.read_bytes() == originals[p.name], p.name  # the regenerated scene is the same scene
        if not p.name.startswith("scene_00001"):
            assert p.stat().st_mtime_ns == mtimes[p.name], p.name  # the others were not rewritten
    assert generate_dataset(tmp_path, 3, 9, cfg).generated == []
    with pytest.raises(InputError, match="other settings"):
        generate_dataset(tmp_path, 3, 10, cfg)


def test_workers_give_the_same_files(tmp_path):
    cfg = _small_config()
    generate_dataset(tmp_path / "serial", 2, 5, cfg)
    generate_dataset(tmp_path / "parallel", 2, 5, cfg, workers=2)
    for p in sorted((tmp_path / "serial").iterdir()):
        assert p.read_bytes() == (tmp_path / "parallel" / p.name).read_bytes(), p.name


def test_bad_arguments_are_input_errors_naming_the_parameter(tmp_path):
    cfg = _small_config()
    for kw, name in (({"n": 0}, "n must"), ({"seed": -1}, "seed must"), ({"workers": 0}, "workers must")):
        args = {"n": 1, "seed": 0} | {k: v for k, v in kw.items() if k in ("n", "seed")}
        extra = {k: v for k, v in kw.items() if k == "workers"}
        with pytest.raises(InputError, match=name):
            generate_dataset(tmp_path / "out", args["n"], args["seed"], cfg, **extra)
    target = tmp_path / "file"
    target.write_text("x")
    with pytest.raises(InputError, match="out_dir must be a folder"):
        generate_dataset(target, 1, 0, cfg)
    assert not (tmp_path / "out").exists()
