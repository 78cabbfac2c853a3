"""Draw what each panel of a recording's Foxglove layout shows (docs/figures/foxglove_layout_panels.png).

Usage (from the repository root)::

    .venv/bin/python tools/draw_layout_panels.py RECORDING.mcap --out FILE.png [--namespace NS]

The layout is the one ``sutton-rl watch --layout`` writes for the recording
(:func:`sutton_rl.results.layout.recording_layout`).  Each panel of one pair is drawn from the
message path the layout gives it, read from the recording and decoded with
``mcap-ros2-support`` (the recording's ``ros2msg`` schemas, as Foxglove reads them):

* **Plot**: ``y`` against ``x`` of every message of the topic, in log-time order;
* **Image**: the last image of the panel's topic (row 0 at the top) as the panel draws it:
  ``value_image_scaled`` (``16UC1``) in the colour map and range of the panel's settings
  (Turbo over 0–65535), or, for a recording without it, ``value_image`` (``32FC1``) as
  Foxglove draws ``32FC1`` (grey, the value × 255 clamped to 0–255: white above 1); beside it
  the last ``value_image`` in Turbo over its own range, with its numbers;
* **Raw Messages**: the first numbers of the last message's array (the panel lists them all);
* **Table**: the last message's array, one row per element.

Matplotlib draws it, not Foxglove (which could not be run where this was written): the
numbers each panel shows, not Foxglove's look.
"""

from __future__ import annotations

import argparse
import sys
import textwrap
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from sutton_rl import contract  # noqa: E402
from sutton_rl.results.layout import (  # noqa: E402
    SCALED_VIEW,
    pair_panels,
    panel_sources,
    path_topic,
    path_value,
    recording_images,
    recording_topics,
)


def _topic_of(path: str, topics: set[str]) -> str:
    topic = path_topic(path, topics)
    if topic is None:
        raise ValueError(f"{path}: the recording has no such topic")
    return topic


def read(recording: Path, topics: set[str]) -> dict[str, list[Any]]:
    """Every decoded message of ``topics``, in log-time order."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    out: dict[str, list[Any]] = {t: [] for t in topics}
    with open(recording, "rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        for _, channel, _, decoded in reader.iter_decoded_messages(topics=sorted(topics), log_time_order=True):
            out[channel.topic].append(decoded)
    return out


def _pair_panels(recording: Path, namespace: str | None) -> list[tuple[str, dict[str, Any]]]:
    """The layout's panels of the pair ``namespace`` (None: the first the recording holds)."""
    found, _ = recording_images([recording])
    if not found:
        raise ValueError("the recording holds no pair's views (trial_summary, a value image, learning_curve)")
    ns = next(iter(found)) if namespace is None else ("/" + namespace.strip("/") if namespace.strip("/") else "")
    if ns not in found:
        raise ValueError(f"the recording holds no views of the pair {namespace!r} (it has {[f or '/' for f in found]})")
    return pair_panels(ns, found[ns])


def _pixels(msg: Any) -> Any:
    """The pixels of a decoded ``sensor_msgs/msg/Image`` (``32FC1`` or ``16UC1``)."""
    return contract.Image(msg.height, msg.width, msg.encoding, bytes(msg.data), msg.step, msg.is_bigendian).pixels()


def foxglove_grey(image: Any) -> Any:
    """The grey levels Foxglove's Image panel draws for a ``32FC1`` image: ``value * 255`` clamped to 0-255."""
    import numpy as np

    # Uint8ClampedArray: clamped, rounded half to even (np.rint), NaN to 0.
    return np.rint(np.clip(np.nan_to_num(np.asarray(image, dtype=np.float64) * 255.0), 0.0, 255.0)).astype(np.uint8)


def panel_data(recording: Path, namespace: str | None = None) -> list[dict[str, Any]]:
    """What each panel of one pair shows: ``kind``, ``title``, ``source`` and its numbers."""
    import numpy as np

    panels = _pair_panels(recording, namespace)
    topics = set(recording_topics(recording))
    wanted = {_topic_of(src, topics) for _, src in panel_sources({"configById": dict(panels)})}
    images = [cfg["imageMode"]["imageTopic"] for _, cfg in panels if "imageMode" in cfg]
    floats = {t: t.rpartition("/")[0] + "/" + contract.VALUE_IMAGE for t in images}
    msgs = read(recording, wanted | {f for f in floats.values() if f in topics})
    out = []
    for pid, cfg in panels:
        kind = pid.split("!")[0]
        d: dict[str, Any] = {"kind": kind, "title": cfg["title"]}
        if kind == "Plot":
            y_src, x_src = cfg["paths"][0]["value"], cfg["xAxisPath"]["value"]
            t = _topic_of(y_src, topics)
            d.update(source=(x_src, y_src), messages=len(msgs[t]),
                     x=np.array([float(path_value(m, x_src, t)) for m in msgs[t]]),
                     y=np.array([float(path_value(m, y_src, t)) for m in msgs[t]]))
        elif kind == "Image":
            mode = cfg["imageMode"]
            t = mode["imageTopic"]
            last = msgs[t][-1]
            d.update(source=t, messages=len(msgs[t]), encoding=last.encoding, image=_pixels(last),
                     colours={k: mode[k] for k in SCALED_VIEW if k in mode})
            if msgs.get(floats[t]):
                d["floats"] = _pixels(msgs[floats[t]][-1])  # the numbers (value_image)
        else:
            src = cfg["topicPath"]
            t = _topic_of(src, topics)
            d.update(source=src, messages=len(msgs[t]),
                     data=np.asarray(path_value(msgs[t][-1], src, t), dtype=float))
        out.append(d)
    return out


def draw(recording: Path, out: Path, namespace: str | None = None) -> Path:
    """Draw one figure of the pair's panels (:func:`panel_data`); the file written."""
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from sutton_rl.files import atomic_write_bytes

    panels = panel_data(recording, namespace)
    fig, axes = plt.subplots(2, 2, figsize=(11, 8.5))
    for ax, d in zip(axes.flat, panels):
        kind = d["kind"]
        if kind == "Plot":
            ax.plot(d["x"], d["y"], ".-", lw=0.8, ms=3)
            ax.set_xlabel(d["source"][0])
            ax.set_ylabel(d["source"][1])
        elif kind == "Image":
            img, colours = d["image"], d["colours"]
            h, w = img.shape
            ax.axis("off")
            panel = ax.inset_axes((0.0, 0.12, 0.42, 0.8))
            if d["encoding"] == contract.SCALED_ENCODING:
                panel.imshow(img, cmap=colours.get("colorMap", "gray"), vmin=colours.get("minValue", 0),
                             vmax=colours.get("maxValue", 10000), origin="upper")  # Foxglove's 16UC1 defaults
                panel.set_title(f"the panel: {colours.get('colorMap', 'grey')} over "
                                f"{colours.get('minValue', 0)}-{colours.get('maxValue', 10000)}", fontsize=8)
            else:
                panel.imshow(foxglove_grey(img), cmap="gray", vmin=0, vmax=255, origin="upper")
                panel.set_title("the panel: Foxglove draws 32FC1\nas value x 255, clamped", fontsize=8)
            shown = [panel]
            if "floats" in d:
                nums = d["floats"]
                mapped = ax.inset_axes((0.47, 0.12, 0.42, 0.8))
                mesh = mapped.imshow(nums, cmap="turbo", origin="upper")
                mapped.set_title(f"value_image: {nums.min() + 0.0:.3g} to {nums.max():.3g}", fontsize=8)
                fig.colorbar(mesh, cax=ax.inset_axes((0.91, 0.12, 0.03, 0.8)), label="cost-to-go (-max_a Q)")
                shown.append(mapped)
            for a in shown:
                a.set_xticks([])
                a.set_yticks([])
            ax.text(0.0, 0.0, f"{d['source']} ({d['encoding']}, {w} x {h}; the last of {d['messages']} messages)",
                    family="monospace", fontsize=8, transform=ax.transAxes)
        else:
            data = d["data"]
            ax.axis("off")
            if kind == "RawMessages":
                head = ", ".join(f"{v:g}" for v in data[:24])
                text = textwrap.fill(f"{d['source']}: the last of {d['messages']} messages, {data.size} numbers "
                                     "(the panel lists all of them)", 60) + "\n\n" + textwrap.fill(
                    f"[{head}{', ...' if data.size > 24 else ''}]", 60)
                ax.text(0.0, 1.0, text, va="top", family="monospace", fontsize=8, transform=ax.transAxes)
            else:
                rows = [[str(i), f"{v:g}"] for i, v in enumerate(data)]
                table = ax.table(cellText=rows, colLabels=["index", "value"], loc="upper center", cellLoc="left")
                table.scale(1.0, 1.3)
                fields = ", ".join(contract.SUMMARY_FIELDS)
                ax.text(0.0, 0.05, textwrap.fill(f"{d['source']}: the last of {d['messages']} messages (the "
                                                 f"fields: {fields})", 60),
                        family="monospace", fontsize=8, transform=ax.transAxes)
        ax.set_title(f"{kind}: {d['title']}", fontsize=10)
    fig.suptitle(f"What each panel of the layout shows, drawn from {recording.name} "
                 "(matplotlib, not a Foxglove screenshot)", fontsize=10)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90)
    plt.close(fig)
    atomic_write_bytes(out, buf.getvalue(), "the panels' picture")
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("recording", type=Path)
    ap.add_argument("--out", type=Path, required=True, help="the PNG to write (docs/figures/foxglove_layout_panels.png)")
    ap.add_argument("--namespace", default=None, help="the pair whose panels to draw (default: the first)")
    args = ap.parse_args(argv)
    try:
        print(draw(args.recording, args.out, args.namespace))
    except (OSError, ValueError) as exc:
        print(f"draw_layout_panels: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
