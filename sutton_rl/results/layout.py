"""A Foxglove layout (the layout JSON the app imports) for a recording, a pair or a sweep folder.

One layout serves live and recorded data: ``sutton-rl watch`` serves the recording's topic
names and types (:mod:`sutton_rl.ros.watch`), so the same file opens a recording
(``sutton-rl watch --layout FILE RECORDING.mcap``) and the live view of the same pairs
(``sutton-rl watch --layout FILE --namespace /pair1``).  Per pair (namespace ``ns``):

* **Plot** "steps per trial": ``ns/trial_summary.data[2]`` against ``ns/trial_summary.data[1]``
  (the trial); Foxglove's message paths have no stride, so the plot draws the summaries, not
  the ``learning_curve`` array (a live viewer sees the trials from when it connected);
* **Image** "value function": ``ns/value_image_scaled`` (16UC1, 0 to 65535 the image's lowest to
  highest cost-to-go, row 0 the top: docs/TOPICS.md) in the Turbo colour map over 0-65535
  (:data:`SCALED_VIEW`; Foxglove colour-maps only 16-bit images, and draws ``32FC1`` as grey
  value × 255, clamped); a recording made without ``value_image_scaled`` gets ``ns/value_image``;
* **Raw Messages** "learning curve": ``ns/learning_curve.data``, the whole curve so far
  (``[trial × field]``, 8 numbers a trial: docs/TOPICS.md);
* **Table** "trial summaries": ``ns/trial_summary.data``;

and per sweep a **Raw Messages** panel of ``/sweep_table.data`` (the JSON table) and a
**Plot** of ``/sweep_progress.data[0]`` (runs done).  :func:`panel_sources` lists each
panel's topic and message path, which the tests look up in a recording (:func:`path_topic`,
:func:`path_value`).
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

from sutton_rl import contract
from sutton_rl.files import atomic_write_text
from sutton_rl.results.sweep_view import SWEEP_PROGRESS, SWEEP_TABLE

#: Topics of a pair a layout shows (their namespace-relative names).
LAYOUT_TOPICS = (contract.TRIAL_SUMMARY, contract.VALUE_IMAGE_SCALED, contract.LEARNING_CURVE)
#: The Image panel's colour settings for ``value_image_scaled`` (Foxglove's ``imageMode``).
SCALED_VIEW: dict[str, Any] = {"colorMode": "colormap", "colorMap": "turbo", "minValue": 0,
                               "maxValue": contract.SCALED_MAX}


def _topic(ns: str, name: str) -> str:
    ns = "/" + ns.strip("/") if ns.strip("/") else ""
    return f"{ns}/{name}"


def pair_panels(ns: str, image_name: str = contract.VALUE_IMAGE_SCALED) -> list[tuple[str, dict[str, Any]]]:
    """``(panel id, config)`` of one pair's panels (its Image panel: ``image_name``, or ``value_image``)."""
    if image_name not in (contract.VALUE_IMAGE_SCALED, contract.VALUE_IMAGE):
        raise ValueError(f"image_name = {image_name!r}: expected {contract.VALUE_IMAGE_SCALED} or "
                         f"{contract.VALUE_IMAGE}")
    tag = ns.strip("/").replace("/", "_") or "root"
    summary, curve = _topic(ns, contract.TRIAL_SUMMARY), _topic(ns, contract.LEARNING_CURVE)
    image = _topic(ns, image_name)
    colours = SCALED_VIEW if image_name == contract.VALUE_IMAGE_SCALED else {}
    return [
        (f"Plot!steps_{tag}", {
            "title": f"{ns or '/'}: steps per trial",
            "paths": [{"value": f"{summary}.data[2]", "enabled": True, "timestampMethod": "receiveTime",
                       "label": "steps"}],
            "xAxisVal": "custom", "xAxisPath": {"value": f"{summary}.data[1]", "enabled": True},
            "showLegend": True, "showXAxisLabels": True, "showYAxisLabels": True}),
        (f"Image!value_{tag}", {"title": f"{ns or '/'}: value function (cost-to-go)",
                                "imageMode": {"imageTopic": image, **colours}}),
        (f"RawMessages!curve_{tag}", {"title": f"{ns or '/'}: learning curve", "topicPath": f"{curve}.data",
                                      "diffEnabled": False, "expansion": "all"}),
        (f"Table!summary_{tag}", {"title": f"{ns or '/'}: trial summaries", "topicPath": f"{summary}.data"}),
    ]


def sweep_panels() -> list[tuple[str, dict[str, Any]]]:
    """``(panel id, config)`` of a sweep's panels."""
    return [
        ("RawMessages!sweep_table", {"title": "sweep: lambda x alpha table", "topicPath": f"/{SWEEP_TABLE}.data",
                                     "diffEnabled": False, "expansion": "all"}),
        ("Plot!sweep_progress", {"title": "sweep: runs done",
                                 "paths": [{"value": f"/{SWEEP_PROGRESS}.data[0]", "enabled": True,
                                            "timestampMethod": "receiveTime", "label": "runs done"}],
                                 "xAxisVal": "timestamp", "showLegend": True}),
    ]


def _split(ids: Sequence[str], direction: str = "row") -> Any:
    """A binary tree of the panels (Foxglove's mosaic layout), alternating row and column."""
    if len(ids) == 1:
        return ids[0]
    half = (len(ids) + 1) // 2
    other = "column" if direction == "row" else "row"
    return {"first": _split(ids[:half], other), "second": _split(ids[half:], other), "direction": direction,
            "splitPercentage": 100.0 * half / len(ids)}


def layout(namespaces: Iterable[str], sweep: bool = False, images: Mapping[str, str] | None = None) -> dict[str, Any]:
    """The layout JSON of the pairs in ``namespaces`` (``""`` or ``"/"``: the root) and a sweep's panels.

    ``images``: the value image a pair's panel shows (namespace -> topic name; default ``value_image_scaled``).
    """
    images = images or {}
    panels = [p for ns in namespaces for p in pair_panels(ns, images.get(ns, contract.VALUE_IMAGE_SCALED))]
    panels += sweep_panels() if sweep else []
    if not panels:
        raise ValueError("a layout of no panels: give at least one pair (namespace) or a sweep")
    return {"configById": dict(panels), "globalVariables": {}, "userNodes": {}, "playbackConfig": {"speed": 1.0},
            "layout": _split([pid for pid, _ in panels])}


def recording_topics(path: str | Path) -> dict[str, str]:
    """``topic -> schema name`` of an MCAP file's channels (from its summary, or a scan)."""
    from mcap.reader import make_reader

    with open(path, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        if summary is not None:
            return {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
        out = {}
        for schema, channel, _ in reader.iter_messages():
            out[channel.topic] = schema.name if schema is not None else ""
        return out


def recording_images(paths: Iterable[str | Path]) -> tuple[dict[str, str], bool]:
    """``namespace -> value image`` of the pairs whose views the recordings hold, and whether they hold a sweep's.

    A pair's views are its ``trial_summary``, ``learning_curve`` and ``value_image_scaled``, or
    ``value_image`` in a recording made before ``value_image_scaled`` was published.
    """
    topics: dict[str, str] = {}
    for p in paths:
        topics.update(recording_topics(p))
    found: dict[str, str] = {}
    for ns in sorted({t.rpartition("/")[0] for t in topics if t.rpartition("/")[2] == contract.TRIAL_SUMMARY}):
        if _topic(ns, contract.LEARNING_CURVE) not in topics:
            continue
        image = next((n for n in (contract.VALUE_IMAGE_SCALED, contract.VALUE_IMAGE) if _topic(ns, n) in topics), None)
        if image is not None:
            found[ns] = image
    return found, f"/{SWEEP_TABLE}" in topics and f"/{SWEEP_PROGRESS}" in topics


def recording_layout(paths: Iterable[str | Path]) -> dict[str, Any]:
    """The layout of the pairs (and the sweep) whose topics the recordings hold; ValueError if none."""
    found, sweep = recording_images(paths)
    if not found and not sweep:
        raise ValueError(f"the recordings hold no pair with {', '.join(LAYOUT_TOPICS)} (or {contract.VALUE_IMAGE}; "
                         "record them with "
                         f"sutton-rl record, whose default topics include them) and no sweep topics")
    return layout(found, sweep, found)


def panel_sources(doc: dict[str, Any]) -> list[tuple[str, str]]:
    """``(panel id, message path)`` of every topic a layout's panels read (``/topic`` alone for an image)."""
    out = []
    for pid, cfg in doc["configById"].items():
        for p in cfg.get("paths", []):
            out.append((pid, p["value"]))
        if "xAxisPath" in cfg:
            out.append((pid, cfg["xAxisPath"]["value"]))
        if "topicPath" in cfg:
            out.append((pid, cfg["topicPath"]))
        if "imageMode" in cfg:
            out.append((pid, cfg["imageMode"]["imageTopic"]))
    return out


def path_topic(path: str, topics: Iterable[str]) -> str | None:
    """The topic a message path (``/ns/trial_summary.data[2]``) reads: the longest of ``topics`` it starts with."""
    return next((t for t in sorted(topics, key=len, reverse=True) if path == t or path.startswith(t + ".")), None)


def path_value(message: Any, path: str, topic: str) -> Any:
    """The value a message path names in a decoded message of ``topic``: its fields and ``[i]`` indices.

    AttributeError where the path names no field, IndexError where an index is out of range.
    """
    value = message
    for part in path[len(topic):].lstrip(".").split(".") if path != topic else []:
        name, _, index = part.partition("[")
        value = getattr(value, name)
        if index:
            value = value[int(index.rstrip("]"))]
    return value


def write_layout(path: str | Path, doc: dict[str, Any]) -> Path:
    """Write the layout JSON atomically; the path."""
    out = Path(path)
    atomic_write_text(out, json.dumps(doc, indent=2) + "\n", "the Foxglove layout")
    return out
