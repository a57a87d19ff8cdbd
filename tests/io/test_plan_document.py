"""The plan document: one writer, one reader, a shipped JSON Schema that the written documents follow."""

from __future__ import annotations

import copy
import json

import pytest

pytest.importorskip("jsonschema", reason="the dev extra (jsonschema) is not installed")

import multicup  # noqa: E402
from multicup.cli import main  # noqa: E402
from multicup.datasets.procedural import bin_scene, two_boxes_scene  # noqa: E402
from multicup.errors import InputError  # noqa: E402
from multicup.io.plan_document import (  # noqa: E402
    PLAN_FORMAT,
    PlanDocument,
    plan_document,
    plan_schema,
    schema_errors,
    write_plan_outputs,
)


@pytest.fixture(scope="module")
def docs():
    """Documents of a multi-cup plan (with seal and surroundings), a single-cup plan and an empty one."""
    out = {}
    s = bin_scene(seed=0)
    out["multi"] = plan_document(multicup.plan(s.observation, s.affordance, "four-cup"), multicup.load_gripper("four-cup"))
    t = two_boxes_scene()
    cfg = multicup.PlannerConfig(single_cup_only=True)
    out["single"] = plan_document(multicup.plan(t.observation, t.affordance, "two-cup", cfg), multicup.load_gripper("two-cup"))
    empty = multicup.plan(t.observation, t.affordance * 0, "two-cup")
    out["none"] = plan_document(empty, multicup.load_gripper("two-cup"))
    return out


def test_documents_of_every_mode_follow_the_schema(docs):
    assert [d["mode"] for d in docs.values()] == ["multi", "single", "none"]
    for name, d in docs.items():
        assert d["format"] == PLAN_FORMAT and list(d)[0] == "format" and list(d)[-1] == "objects"
        assert schema_errors(d) == [], name
    assert docs["multi"]["best"]["seal"] and docs["multi"]["surroundings"]["kind"] in ("container", "support", "none")


@pytest.mark.parametrize("breakage, where", [
    (lambda d: d.pop("format"), "(top)"),
    (lambda d: d.update(mode="both"), "mode"),
    (lambda d: d["best"]["robot"].pop("flange"), "best/robot"),
    (lambda d: d["best"].update(position=[0.0, 0.0]), "best/position"),
    (lambda d: d["best"].update(n_active=0), "best/n_active"),
    (lambda d: d.update(surprise=1), "(top)"),
    (lambda d: d["T_world_camera"].pop(), "T_world_camera"),
])
def test_the_schema_catches_a_broken_document(docs, breakage, where):
    d = copy.deepcopy(docs["multi"])
    breakage(d)
    errors = schema_errors(d)
    assert errors and errors[0].startswith(where), errors


def test_the_reader_reads_what_the_writer_wrote_and_refuses_others(docs, tmp_path):
    s = two_boxes_scene()
    p = multicup.plan(s.observation, s.affordance, "two-cup")
    write_plan_outputs(tmp_path, p, s.affordance, s.observation.intrinsics, s.observation.depth)
    doc = PlanDocument.read(tmp_path)
    assert doc.data == json.loads((tmp_path / "plan.json").read_text()) and doc.mode == p.mode
    assert doc.to_json() == (tmp_path / "plan.json").read_text()
    assert schema_errors(doc.data) == []
    legacy = dict(doc.data)
    legacy.pop("format")  # written before the key existed: read as version 1
    assert PlanDocument.checked(legacy).mode == p.mode
    for bad, msg in ((dict(doc.data, format="multicup-plan/9"), "format 'multicup-plan/9'"),
                     ({"old": True}, "no 'mode'"), (dict(doc.data, mode="x"), "mode must be"),
                     (dict(doc.data, T_world_camera=[[1, 0], [0, 1]]), "4x4")):
        with pytest.raises(InputError, match=msg):
            PlanDocument.checked(bad)
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="has no plan.json"):
        PlanDocument.read(tmp_path / "empty")
    with pytest.raises(InputError, match="cannot read"):
        PlanDocument.read(tmp_path / "plan.png")


def test_plan_schema_flag_prints_the_shipped_schema(capsys):
    assert main(["plan", "--schema"]) == 0
    assert json.loads(capsys.readouterr().out) == plan_schema()
    assert main(["plan", "--depth", "x.npy", "--intrinsics", "K.txt"]) == 2
    assert "--out FOLDER is required" in capsys.readouterr().err
