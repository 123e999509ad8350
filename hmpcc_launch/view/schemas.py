"""JSON schemas of the MCAP channels: Foxglove's well-known ones, and the project's own.

Foxglove recognises a well-known message by its schema name (``foxglove.SceneUpdate``,
``foxglove.Log``) with ``jsonschema`` encoding; the schemas below follow Foxglove's published
JSON schemas (same names, fields and required lists; descriptions left out).  Schemas are
written inline, without ``$ref``, as Foxglove's own are.  The ``hmpcc.*`` schemas carry the
data itself (states, metrics, plans, predictions) with plain numeric fields, so that Foxglove's
Plot panel plots ``/metrics.H`` and ``/metrics.E`` directly.
"""

from __future__ import annotations

import json


def _obj(title: str | None, props: dict, required=None) -> dict:
    out = {"type": "object", "properties": props,
           "required": list(props) if required is None else list(required)}
    if title:
        out["title"] = title
    return out


def _num() -> dict:
    return {"type": "number"}


def _arr(items: dict) -> dict:
    return {"type": "array", "items": items}


def _time(title="time") -> dict:
    return _obj(title, {"sec": {"type": "integer", "minimum": 0},
                        "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999}})


def _duration() -> dict:
    return _obj("duration", {"sec": {"type": "integer"},
                             "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999}})


def _xyz(title: str) -> dict:
    return _obj(title, {"x": _num(), "y": _num(), "z": _num()})


def _color() -> dict:
    return _obj("foxglove.Color", {"r": _num(), "g": _num(), "b": _num(), "a": _num()})


def _pose() -> dict:
    return _obj("foxglove.Pose", {
        "position": _xyz("foxglove.Vector3"),
        "orientation": _obj("foxglove.Quaternion",
                            {"x": _num(), "y": _num(), "z": _num(), "w": _num()})})


def _enum(title: str, names: list[str]) -> dict:
    return {"title": title, "oneOf": [{"title": n, "const": i} for i, n in enumerate(names)]}


def _primitives() -> dict:
    pose, color, vec = _pose(), _color(), _xyz("foxglove.Vector3")
    point = _xyz("foxglove.Point3")
    return {
        "arrows": _arr(_obj("foxglove.ArrowPrimitive", {
            "pose": pose, "shaft_length": _num(), "shaft_diameter": _num(),
            "head_length": _num(), "head_diameter": _num(), "color": color})),
        "cubes": _arr(_obj("foxglove.CubePrimitive", {"pose": pose, "size": vec, "color": color})),
        "spheres": _arr(_obj("foxglove.SpherePrimitive",
                             {"pose": pose, "size": vec, "color": color})),
        "cylinders": _arr(_obj("foxglove.CylinderPrimitive", {
            "pose": pose, "size": vec, "bottom_scale": _num(), "top_scale": _num(),
            "color": color})),
        "lines": _arr(_obj("foxglove.LinePrimitive", {
            "type": _enum("foxglove.LineType", ["LINE_STRIP", "LINE_LOOP", "LINE_LIST"]),
            "pose": pose, "thickness": _num(), "scale_invariant": {"type": "boolean"},
            "points": _arr(point), "color": color, "colors": _arr(color),
            "indices": _arr({"type": "integer", "minimum": 0})})),
        "triangles": _arr(_obj("foxglove.TriangleListPrimitive", {
            "pose": pose, "points": _arr(point), "color": color, "colors": _arr(color),
            "indices": _arr({"type": "integer", "minimum": 0})})),
        "texts": _arr(_obj("foxglove.TextPrimitive", {
            "pose": pose, "billboard": {"type": "boolean"}, "font_size": _num(),
            "scale_invariant": {"type": "boolean"}, "color": color, "text": {"type": "string"}})),
        "models": _arr(_obj("foxglove.ModelPrimitive", {
            "pose": pose, "scale": vec, "color": color, "override_color": {"type": "boolean"},
            "url": {"type": "string"}, "media_type": {"type": "string"},
            "data": {"type": "string", "contentEncoding": "base64"}})),
    }


def scene_update() -> dict:
    entity = _obj("foxglove.SceneEntity", {
        "timestamp": _time(), "frame_id": {"type": "string"}, "id": {"type": "string"},
        "lifetime": _duration(), "frame_locked": {"type": "boolean"},
        "metadata": _arr(_obj("foxglove.KeyValuePair",
                              {"key": {"type": "string"}, "value": {"type": "string"}})),
        **_primitives()})
    deletion = _obj("foxglove.SceneEntityDeletion", {
        "timestamp": _time(), "type": _enum("foxglove.SceneEntityDeletionType",
                                            ["MATCHING_ID", "ALL"]),
        "id": {"type": "string"}})
    return _obj("foxglove.SceneUpdate", {"deletions": _arr(deletion), "entities": _arr(entity)})


def log() -> dict:
    return _obj("foxglove.Log", {
        "timestamp": _time(),
        "level": _enum("foxglove.LogLevel", ["UNKNOWN", "DEBUG", "INFO", "WARNING", "ERROR",
                                             "FATAL"]),
        "message": {"type": "string"}, "name": {"type": "string"}, "file": {"type": "string"},
        "line": {"type": "integer", "minimum": 0}})


def _nullable_num() -> dict:
    return {"type": ["number", "null"]}


def world_state() -> dict:
    agent = _obj(None, {"id": {"type": "integer"}, "x": _num(), "y": _num(), "theta": _num()})
    return _obj("hmpcc.WorldState", {"timestamp": _time(), "step": {"type": "integer"},
                                     "t": _num(), "robots": _arr(agent), "humans": _arr(agent)})


def metrics() -> dict:
    return _obj("hmpcc.Metrics", {
        "timestamp": _time(), "step": {"type": "integer"}, "t": _num(), "H": _nullable_num(),
        "E": _nullable_num(), "Hr": _nullable_num(), "robots": {"type": "integer"},
        "min_robot_human": _nullable_num(), "min_robot_obstacle": _nullable_num(),
        "min_robot_robot": _nullable_num()})


def plans() -> dict:
    xy = _obj(None, {"x": _num(), "y": _num()})
    return _obj("hmpcc.Plans", {
        "timestamp": _time(), "step": {"type": "integer"},
        "plans": _arr(_obj(None, {"robot": {"type": "integer"}, "points": _arr(xy)}))})


def predictions() -> dict:
    row = _obj(None, {"j": {"type": "integer"}, "x": _num(), "y": _num(), "sxx": _num(),
                      "sxy": _num(), "syy": _num()})
    return _obj("hmpcc.Predictions", {
        "timestamp": _time(), "step": {"type": "integer"},
        "predictions": _arr(_obj(None, {"robot": {"type": "integer"},
                                        "human": {"type": "integer"}, "horizon": _arr(row)}))})


# topic -> (schema name, schema)
CHANNELS = {
    "/map": scene_update,
    "/scene": scene_update,
    "/events": log,
    "/states": world_state,
    "/metrics": metrics,
    "/plans": plans,
    "/predictions": predictions,
}


def schema_bytes(topic: str) -> tuple[str, bytes]:
    """(schema name, JSON schema bytes) of a topic."""
    schema = CHANNELS[topic]()
    return schema["title"], json.dumps(schema, separators=(",", ":")).encode()
