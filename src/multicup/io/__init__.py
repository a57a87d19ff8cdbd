"""Frames in and plans out: :mod:`multicup.io.frame_source` reads a frame and its side inputs from files
(:class:`~multicup.io.frame_source.FrameSource`, :func:`~multicup.io.frame_source.load_frame`);
:mod:`multicup.io.plan_document` writes and reads the ``plan.json`` document and ships its JSON Schema."""

from multicup.io.frame_source import FrameSource, InputsRecord, LoadedFrame, load_frame, read_observation
from multicup.io.plan_document import PLAN_FORMAT, PlanDocument, plan_document, plan_schema, schema_errors

__all__ = ["PLAN_FORMAT", "FrameSource", "InputsRecord", "LoadedFrame", "PlanDocument", "load_frame", "plan_document",
           "plan_schema", "read_observation", "schema_errors"]
