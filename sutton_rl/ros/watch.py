"""``sutton-rl watch`` / ``ros2 run sutton_rl watch``: pairs and a sweep served live to Foxglove.

The node follows one or more pairs (parameter ``namespaces``; empty: every pair it finds on
the graph by its ``trial_summary`` topic) and optionally a sweep folder (``sweep``), and serves
them over the Foxglove WebSocket protocol (``foxglove.sdk.v1``) with the Foxglove SDK.  Each
channel carries a recording's topic name and encoding: a ``ros2msg`` schema (the text the
recorder writes, :func:`sutton_rl.mcap.metadata.message_definition`) and the CDR bytes as they
crossed the wire (the ROS subscriptions are raw), so one Foxglove layout
(:mod:`sutton_rl.results.layout`) serves live and recorded data.

Per pair: ``learning_curve``, ``value_image``, ``value_image_scaled``, ``trial_summary``, and, with
``step_every`` N > 0, every N-th ``state`` and ``action`` message (the channel's metadata says so).  Per sweep:
``/sweep_table`` and ``/sweep_progress`` (:mod:`sutton_rl.results.sweep_view`), read from the
journal without its lock, never changed.

**Late viewers.**  The WebSocket has no latching: the node keeps the latest ``learning_curve``
(the whole curve so far), the two value images, ``sweep_table`` and ``sweep_progress`` and logs them
again when a client subscribes to their channel (the SDK's ``ServerListener.on_subscribe``
queues the channel; the node's thread sends, in order with the live messages).
The SDK sends a message to every subscriber of its channel, so a viewer already subscribed
gets that message twice; each of these messages is a whole state, not an increment, so
nothing is counted twice.

**Nothing to act on.**  The server advertises no capabilities (no client publish, services,
parameters or connection graph): anyone who can reach the port can only look.  It listens on
``host`` 127.0.0.1 by default.

The Foxglove SDK is an extra (``pip install "sutton_rl[watch]"``); this is the only module of
the package that imports it, and only when the node starts: without it the program refuses in
one line naming that command.
"""

from __future__ import annotations

import argparse
import collections
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import Image
from std_msgs.msg import Float64MultiArray, Int64MultiArray

from sutton_rl import contract
from sutton_rl.experiment import ConfigError
from sutton_rl.mcap.metadata import message_definition, normalize_type
from sutton_rl.results.sweep_view import (
    SWEEP_PROGRESS,
    SWEEP_TABLE,
    RateMeter,
    SweepTable,
    encode_progress,
    load_folder_sweep,
    progress_data,
    sweep_table,
)
from sutton_rl.ros import qos
from sutton_rl.ros.params import check_command_line, declare
from sutton_rl.sweep.journal import JOURNAL_NAME
from sutton_rl.sweep.spec import SweepError

PROG = "sutton-rl watch"
INSTALL = 'pip install "sutton_rl[watch]"'
DEFAULT_PORT = 8765  # Foxglove's
DEFAULT_HOST = "127.0.0.1"
#: Seconds between looks for new pairs on the graph (``namespaces`` empty).
DISCOVERY_PERIOD = 1.0
#: Seconds at most between a client's subscription and the latest message sent to it.
RESEND_PERIOD = 0.05
_MSG_CLASSES = {contract.FLOAT64_MULTI_ARRAY: Float64MultiArray, contract.INT64_MULTI_ARRAY: Int64MultiArray,
                contract.IMAGE: Image}
#: A pair's channels that are a whole state (kept and sent again to a late subscriber).
LATCHED = (contract.LEARNING_CURVE, contract.VALUE_IMAGE, contract.VALUE_IMAGE_SCALED)
#: A pair's trial-level channels (always served) and its per-step ones (``step_every`` > 0).
PAIR_TOPICS = (contract.TRIAL_SUMMARY, contract.LEARNING_CURVE, contract.VALUE_IMAGE, contract.VALUE_IMAGE_SCALED)
STEP_TOPICS = (contract.STATE, contract.ACTION)


class WatchUnavailable(RuntimeError):
    """The Foxglove SDK cannot be imported (one line naming the pip command)."""


def import_foxglove() -> Any:
    """The ``foxglove`` module, or :class:`WatchUnavailable` saying how to install it."""
    try:
        import foxglove
    except ImportError as exc:
        raise WatchUnavailable(f"the Foxglove SDK is not installed ({exc}); install it with: {INSTALL}") from None
    return foxglove


@dataclass(frozen=True)
class WatchConfig:
    """The node's parameters, validated once."""

    host: str = DEFAULT_HOST
    port: int = DEFAULT_PORT
    namespaces: tuple[str, ...] = ()
    sweep: str = ""
    step_every: int = 0
    sweep_period: float = 1.0

    def __post_init__(self) -> None:
        if not isinstance(self.host, str) or not self.host.strip():
            raise ConfigError(f"host = {self.host!r} is invalid: an address to listen on, e.g. {DEFAULT_HOST}")
        if not 0 <= self.port <= 65535:
            raise ConfigError(f"port = {self.port!r} is invalid: 0 (any free port) to 65535")
        for ns in self.namespaces:
            bad = not ns or any(c.isspace() for c in ns) or "//" in ns
            if bad:
                raise ConfigError(f"namespaces[] = {ns!r} is invalid: a pair's namespace, e.g. /pair1 (or / for "
                                  "the root)")
        if self.sweep and Path(self.sweep).exists() and not Path(self.sweep).is_dir():
            raise ConfigError(f"sweep = {self.sweep!r} is invalid: a sweep's folder (its --out), not a file")
        if self.step_every < 0:
            raise ConfigError(f"step_every = {self.step_every!r} is invalid: 0 (no per-step channels) or N >= 1 "
                              "(every N-th state and action message)")


def _fq(ns: str, name: str) -> str:
    ns = ns.strip("/")
    return f"/{ns}/{name}" if ns else f"/{name}"


class _Relay:
    """One Foxglove channel fed by one ROS topic (or by the node), keeping its latest message if latched."""

    def __init__(self, fg: Any, ctx: Any, topic: str, type_name: str, latched: bool,
                 metadata: dict[str, str] | None = None, every: int = 1) -> None:
        name = normalize_type(type_name)
        schema = fg.Schema(name=name, encoding="ros2msg", data=message_definition(name).encode())
        self.channel = fg.Channel(topic, schema=schema, message_encoding="cdr", context=ctx, metadata=metadata or {})
        self.topic = topic
        self.latched = latched
        self.every = max(1, every)
        self.seen = 0
        self.sent = 0
        self._latest: bytes | None = None

    def relay(self, raw: bytes) -> None:
        """A message of the topic: sent on (every ``every``-th), kept if latched."""
        self.seen += 1
        if (self.seen - 1) % self.every:
            return
        if self.latched:
            self._latest = raw
        self.channel.log(raw, log_time=time.time_ns())
        self.sent += 1

    def resend(self) -> None:
        """Send the latest message again (a client subscribed)."""
        if self._latest is not None:
            self.channel.log(self._latest, log_time=time.time_ns())

    def close(self) -> None:
        self.channel.close()


class _Listener:
    """The server's callbacks (its own thread): a new subscription is queued for the node's thread.

    Nothing is logged from here: with one thread sending, each channel's messages stay in
    order (a resend of the latest cannot overtake a newer live message, so the latest stays
    the last), and no lock is shared between the SDK's thread and the node's.
    """

    def __init__(self, node: WatchNode) -> None:
        self._node = node

    def on_subscribe(self, client: Any, channel: Any) -> None:
        self._node.resend_queue.append(channel.topic)

    def on_unsubscribe(self, client: Any, channel: Any) -> None:
        return None


class WatchNode(Node):
    """Follows pairs and a sweep folder; serves them on a Foxglove WebSocket server."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("watch", **kwargs)
        fixed = {"read_only": True}
        declare(self, "host", DEFAULT_HOST, ParameterDescriptor(
            description="address the WebSocket server listens on (127.0.0.1: this machine only)", **fixed))
        declare(self, "port", DEFAULT_PORT, ParameterDescriptor(
            description="port of the WebSocket server (8765: Foxglove's default; 0: any free port)",
            integer_range=[IntegerRange(from_value=0, to_value=65535, step=1)], **fixed))
        declare(self, "namespaces", Parameter.Type.STRING_ARRAY, ParameterDescriptor(
            description="the pairs to follow (e.g. ['/pair1']); empty: every pair on the graph", **fixed))
        declare(self, "sweep", "", ParameterDescriptor(
            description="a sweep folder (its --out) whose table and progress to serve; empty: none", **fixed))
        declare(self, "step_every", 0, ParameterDescriptor(
            description="serve every N-th state and action message of each pair; 0: no per-step channels",
            integer_range=[IntegerRange(from_value=0, to_value=2**31 - 1, step=1)], **fixed))
        declare(self, "sweep_period", 1.0, ParameterDescriptor(
            description="seconds between readings of the sweep's journal",
            floating_point_range=[FloatingPointRange(from_value=0.05, to_value=3600.0, step=0.0)], **fixed))
        p = self.get_parameter
        ns_param = self.get_parameter_or("namespaces", Parameter("namespaces", value=[]))
        self.config = WatchConfig(str(p("host").value), int(p("port").value), tuple(ns_param.value or ()),
                                  str(p("sweep").value), int(p("step_every").value), float(p("sweep_period").value))
        fg = import_foxglove()
        self._fg = fg
        self._fg_ctx = fg.Context()
        self.relays: dict[str, _Relay] = {}
        #: Topics a client subscribed to (the server's thread appends, the node's thread sends).
        self.resend_queue: collections.deque[str] = collections.deque()
        # A timer, not a guard condition: rclpy's EventsExecutor has none.
        self.create_timer(RESEND_PERIOD, self._resend)
        self.pairs: list[str] = []
        self._subs: list[Any] = []
        self._closed = False
        try:
            # No capabilities: no client publish, services, parameters or connection graph.
            self.server = fg.start_server(name="sutton_rl watch", host=self.config.host, port=self.config.port,
                                          capabilities=[], server_listener=_Listener(self), context=self._fg_ctx)
        except Exception as exc:  # noqa: BLE001 - the SDK raises its own error types (a port in use...)
            raise ConfigError(f"cannot serve on {self.config.host}:{self.config.port}: {exc}") from None
        self.port = int(self.server.port)
        for ns in self.config.namespaces:
            self._follow(ns)
        self._discovery = None if self.config.namespaces else self.create_timer(DISCOVERY_PERIOD, self._discover)
        self._sweep: SweepTable | None = None
        self._sweep_def: Any = None
        self._sweep_stamp: tuple[int, int] | None = None
        self._sweep_said = ""
        self._rate = RateMeter()
        if self.config.sweep:
            self.relays[f"/{SWEEP_TABLE}"] = _Relay(fg, self._fg_ctx, f"/{SWEEP_TABLE}", contract.STRING, True,
                                                    {"sweep": self.config.sweep})
            self.relays[f"/{SWEEP_PROGRESS}"] = _Relay(
                fg, self._fg_ctx, f"/{SWEEP_PROGRESS}", contract.FLOAT64_MULTI_ARRAY, True,
                {"sweep": self.config.sweep, "fields": "runs_done,runs_total,runs_per_s,eta_s"})
            self.create_timer(self.config.sweep_period, self._read_sweep)
            self._read_sweep()
        if not self.config.namespaces:
            self._discover()
        self.get_logger().info(
            f"serving on ws://{self.config.host}:{self.port} (Foxglove: Open connection, Foxglove WebSocket); "
            + (f"following {list(self.config.namespaces)}" if self.config.namespaces else "following every pair")
            + (f" and the sweep {self.config.sweep}" if self.config.sweep else ""))

    def _resend(self) -> None:
        while self.resend_queue:
            relay = self.relays.get(self.resend_queue.popleft())
            if relay is not None:
                relay.resend()

    # -- pairs

    def _follow(self, ns: str) -> None:
        """Subscribe to one pair's topics and open their channels."""
        if ns in self.pairs:
            return
        self.pairs.append(ns)
        topics = list(PAIR_TOPICS) + (list(STEP_TOPICS) if self.config.step_every else [])
        for name in topics:
            fq = _fq(ns, name)
            t = contract.TOPICS[name]
            step = name in STEP_TOPICS
            meta = {"namespace": ns or "/"}
            if step:
                meta["decimation"] = f"every {self.config.step_every}-th message of {fq}"
                meta["step_every"] = str(self.config.step_every)
            relay = _Relay(self._fg, self._fg_ctx, fq, t.type, name in LATCHED, meta,
                           self.config.step_every if step else 1)
            self.relays[fq] = relay
            self._subs.append(self.create_subscription(_MSG_CLASSES[t.type], fq, relay.relay,
                                                       qos.topic_profile(name), raw=True))
        self.get_logger().info(f"following the pair {ns or '/'} (its value_image changes with each weights message: "
                               "every snapshot_every trials, or only at the run's end with the learner's default 0)")

    def _discover(self) -> None:
        """Follow every pair whose ``trial_summary`` appeared on the graph."""
        suffix = "/" + contract.TRIAL_SUMMARY
        for name, _ in self.get_topic_names_and_types():
            if name.endswith(suffix):
                self._follow(name[: -len(suffix)] or "/")

    # -- the sweep

    def _read_sweep(self) -> None:
        folder = Path(self.config.sweep)
        try:
            st = (folder / JOURNAL_NAME).stat()
            stamp = (st.st_mtime_ns, st.st_size)
        except OSError:
            stamp = (0, 0)
        try:
            if self._sweep_def is None:
                self._sweep_def = load_folder_sweep(folder)
                from sutton_rl.sweep.plan import plan

                self._cells = plan(self._sweep_def)
            if stamp != self._sweep_stamp or self._sweep is None:
                self._sweep = sweep_table(folder, self._sweep_def, self._cells)
                self._sweep_stamp = stamp
                self.relays[f"/{SWEEP_TABLE}"].relay(contract.encode_string(self._sweep.to_json()))
        except (SweepError, ConfigError, OSError) as exc:
            if str(exc) != self._sweep_said:  # said once per reason; the node goes on reading
                self._sweep_said = str(exc)
                self.get_logger().warning(f"sweep {folder}: {exc}")
            return
        self._rate.update(time.monotonic(), self._sweep.done)
        self.relays[f"/{SWEEP_PROGRESS}"].relay(encode_progress(progress_data(self._sweep, self._rate.rate)))

    # -- the end

    def close(self) -> None:
        """Stop the server and close the channels (idempotent)."""
        if self._closed:
            return
        self._closed = True
        for relay in self.relays.values():
            relay.close()
        self.server.stop()

    def destroy_node(self) -> None:
        self.close()
        super().destroy_node()


def _usage() -> str:
    return (f"usage: {PROG} [--ros-args -p namespaces:=[/pair1] -p sweep:=FOLDER -p port:={DEFAULT_PORT} "
            f"-p host:={DEFAULT_HOST} -p step_every:=0]\n"
            f"       {PROG} --layout FILE [RECORDING.mcap ...] [--namespace NS ...] [--sweep]\n\n"
            "Serves the pairs (every pair on the graph unless namespaces is given) and a sweep folder to\n"
            "Foxglove over its WebSocket protocol; --layout writes a Foxglove layout for recordings or\n"
            f"pairs and exits (docs/RECORDING.md).  Needs the Foxglove SDK: {INSTALL}")


def layout_main(args: list[str]) -> int:
    """``--layout FILE [RECORDING ...] [--namespace NS ...] [--sweep]``: write the layout; the exit status."""
    from sutton_rl.results.layout import layout, recording_layout, write_layout

    parser = argparse.ArgumentParser(prog=PROG, description="write a Foxglove layout")
    parser.add_argument("--layout", required=True, metavar="FILE", help="the layout JSON to write")
    parser.add_argument("recordings", nargs="*", help="MCAP recordings whose pairs the layout shows")
    parser.add_argument("--namespace", action="append", default=[], help="a pair's namespace (repeatable)")
    parser.add_argument("--sweep", action="store_true", help="add the sweep table and progress panels")
    a = parser.parse_args(args)
    try:
        doc = recording_layout(a.recordings) if a.recordings else layout(a.namespace or ["/"], a.sweep)
        path = write_layout(a.layout, doc)
    except (ValueError, OSError) as exc:
        print(f"{PROG}: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {path}: {len(doc['configById'])} panels (Foxglove: Layouts, Import from file)")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Run the watch node until SIGINT / SIGTERM (or write a layout with ``--layout``)."""
    args = list(sys.argv[1:] if argv is None else argv)
    if any(a == "--layout" or a.startswith("--layout=") for a in args):
        return layout_main(args)
    refused = check_command_line(PROG, args, _usage)
    if refused is not None:
        return refused
    try:
        import_foxglove()
    except WatchUnavailable as exc:
        print(f"{PROG}: {exc}", file=sys.stderr)
        return 2
    from rclpy.experimental import EventsExecutor

    from sutton_rl.ros.main import run_node, spin_slice

    return run_node(PROG, args, lambda ctx: WatchNode(context=ctx), EventsExecutor, spin=spin_slice,
                    errors=(ConfigError, WatchUnavailable))


if __name__ == "__main__":
    raise SystemExit(main())
