"""The one lifecycle of every node program: context, signals, spin, ordered shutdown.

Every node program (learner, plant, plant host, recorder, sweep worker, and the
experiment manager node) is ``return run_node(...)`` in its ``main()``.

**Why not rclpy's signal handlers.**  With ``SignalHandlerOptions.ALL`` a signal shuts
the context down at once, from rclpy's helper thread, while the main thread may be in
the middle of a callback; and SIGINT also raises ``KeyboardInterrupt`` wherever the main
thread happens to be.  Both were measured: a ``KeyboardInterrupt`` inside the learner's
watchdog timer is logged by the EventsExecutor as ``[FATAL] ... Exception in 'timers'
callback``, and a callback that publishes just after the shutdown dies with ``RCLError:
publisher's context is invalid`` (exit 1, ``weights_out`` never written).

So :func:`run_node` installs SIGINT/SIGTERM handlers that only *record* the signal
(nothing can fail at an arbitrary point), spins in slices of at most
:data:`SPIN_SLICE_S`, and after the slice in which a signal came shuts down in order:

1. leave the spin loop (no callback runs any more) and cancel the node's timers;
2. ``finish(node)``: the node's last words while the context is still valid (the learner
   stops its run, saves ``weights_out`` and waits until the last trial is acknowledged);
3. shut the executor down and destroy the node;
4. shut the context down, put the previous signal handlers back.

A signal during 2-4 is recorded and changes nothing (``ros2 launch`` escalates to
SIGTERM and SIGKILL by itself if a node takes too long).  Exit status: 0 after a signal
or when the node is ``done``; 2 when the node cannot be built with its parameters (one
line on stderr, no traceback); 1 when ``finish`` failed (its reason is logged) or a
bounded end took too long (``Timeout (…)!`` and the stacks on stderr, see below); 3
(:data:`EXIT_OUTPUT_FAILED`) when the node could not write an output it was asked for (the
learner's ``weights_out`` on a full disk, a recording that lost trials): it said so in one
error line (:func:`output_not_written`: the path, the free bytes, what) and went on, and
the previous file, if any, is as it was; 4 when a learner with ``exit_on_done`` refused its
run because another learner serves ``start_run`` in its namespace
(:data:`sutton_rl.ros.learner.EXIT_REFUSED`); -14 when the process outlived its bound after
:func:`run_node` returned.

The ordered end can hang in the middleware: a fresh clone's ``make test`` saw a learner
that had said ``run 0 done`` and saved its weights stay up until the test SIGKILLed it 15
s after its SIGINT (once: test/dds/test_shutdown.py sends 40 signals per run, and its
other runs on record, over 30, passed; Fast DDS has open reports of deadlocks in entity
destruction).  So a program that exits as soon as :func:`run_node` returns (the learner,
the plant, the plant host) asks for a bound, ``teardown_timeout``
(:data:`TEARDOWN_TIMEOUT_S`):

* steps 2-4 get :data:`FLUSH_TIMEOUT_S` + ``teardown_timeout`` s; past that, ``faulthandler``
  writes every thread's Python stack to stderr and ends the process with exit status 1
  (its watchdog is a thread of C: a deadlock that holds the GIL is ended too);
* what follows (the interpreter's own shutdown, the middleware's static destructors, where
  ``faulthandler`` no longer watches) gets ``teardown_timeout`` s more; past that SIGALRM,
  left at its default action, ends the process (exit status -14, no stack).

Programs whose last words write files (the recorder closes its MCAP file in
``destroy_node``; the experiment manager and the Gymnasium plant close what they opened)
are not bounded: a slow close under load must not be cut short.
"""

from __future__ import annotations

import faulthandler
import math
import signal
import sys
import threading
from collections.abc import Callable, Sequence
from types import FrameType
from typing import Any, TypeVar

import rclpy
from rclpy.context import Context
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions
from rclpy.task import Future

from sutton_rl.ros.params import warn_unknown

#: Longest slice of spinning between two looks at the signal flag: a signal ends the
#: node within about this long (the slices' own cost is negligible: ~10 wake-ups/s idle).
SPIN_SLICE_S = 0.1
#: Longest wait of a node's last words for its subscribers' acknowledgements (the plant's and
#: the learner's ``flush``).  Well under ``ros2 launch``'s 5 s between SIGINT and SIGTERM: a
#: subscriber that is gone without a word (its participant not yet timed out) never
#: acknowledges, and a 5 s wait got the plant SIGTERMed under load (measured with the real
#: ``ros2 launch``, test/dds/test_launch.py).
FLUSH_TIMEOUT_S = 2.5

#: The bound a program asks for (``run_node(teardown_timeout=...)``): its last words and
#: teardown get :data:`FLUSH_TIMEOUT_S` + this, its process's exit this more (see the module
#: docstring).  A learner's end then takes at most 7.5 s, under ``ros2 launch``'s 10 s from
#: SIGINT to SIGKILL, unless the exit itself hangs.
TEARDOWN_TIMEOUT_S = 5.0

#: Exit status of a node program that could not write an output it was asked for
#: (:func:`output_not_written`); documented in docs/TOPICS.md, "Ending a node".
EXIT_OUTPUT_FAILED = 3
#: The node attribute listing the outputs it could not write (one line each).
_NOT_WRITTEN = "outputs_not_written"

#: The signals a node program ends on.
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)

N = TypeVar("N", bound=Node)


class StopRequest:
    """SIGINT/SIGTERM recorded as a flag; installed for the lifetime of a ``with`` block.

    The handler only stores the signal number: it runs in the main thread between any two
    bytecodes (inside a callback too), so doing anything more there is what made the
    shutdowns racy.  Outside the main thread (a node run in a test's thread) nothing is
    installed and only :meth:`request` sets the flag.
    """

    def __init__(self, interrupt: bool = False) -> None:
        """``interrupt``: the first signal also raises ``KeyboardInterrupt`` (see :func:`run_node`)."""
        self.signum: int | None = None
        self.interrupt = interrupt
        self._previous: dict[int, Any] = {}

    def __call__(self, signum: int, frame: FrameType | None) -> None:
        """The signal handler: remember the first signal (later ones change nothing)."""
        if self.signum is None:
            self.signum = signum
            if self.interrupt and frame is not None:
                raise KeyboardInterrupt(signal.Signals(signum).name)

    def request(self, signum: int = signal.SIGINT) -> None:
        """Ask the loop to stop as if ``signum`` had arrived."""
        self(signum, None)

    @property
    def requested(self) -> bool:
        """True once a stop signal came."""
        return self.signum is not None

    @property
    def name(self) -> str:
        """The signal's name (``SIGINT``), or '' when none came."""
        return "" if self.signum is None else signal.Signals(self.signum).name

    def __enter__(self) -> StopRequest:
        if threading.current_thread() is threading.main_thread():
            for sig in STOP_SIGNALS:
                self._previous[sig] = signal.signal(sig, self)
        return self

    def __exit__(self, *exc: object) -> None:
        for sig, previous in self._previous.items():
            signal.signal(sig, previous)
        self._previous.clear()


def spin_once(node: Node, executor: Any, timeout: float) -> None:
    """The default slice: ``executor.spin_once`` for at most ``timeout`` s."""
    executor.spin_once(timeout_sec=timeout)


#: With rclpy 7.1.6 here, ``EventsExecutor.spin()`` and its spins without a timeout were
#: seen never to run a callback, so the node spins in slices with a finite timeout (the
#: slice length is :func:`run_node`'s, which looks at the signal flag
#: between two slices). ``spin_until_future_complete`` on a future that never completes
#: runs every callback of the slice inside the executor, without a Python round per message.
_NEVER: Future = Future()


def spin_slice(node: Node, executor: Any, timeout: float) -> None:
    """One slice for an ``EventsExecutor`` (see :data:`_NEVER`): every callback due in ``timeout`` s."""
    executor.spin_until_future_complete(_NEVER, timeout_sec=timeout)


def cancel_timers(node: Node) -> None:
    """Cancel every timer of ``node`` (step 1 of the shutdown: no watchdog fires during ``finish``)."""
    for timer in list(node.timers):
        timer.cancel()


def spin_until_stopped(node: N, executor: Any, stop: StopRequest | None = None, *,
                       spin: Callable[[N, Any, float], None] = spin_once,
                       done: Callable[[N], bool] | None = None) -> None:
    """Spin ``node`` (already added to ``executor``) in slices until a stop, ``done(node)`` or the context's end.

    The loop of :func:`run_node`; ``stop`` None: only the context's end (or ``done``) ends it.
    """
    context = node.context
    try:
        while not (stop is not None and stop.requested) and context.ok() and not (done is not None and done(node)):
            spin(node, executor, SPIN_SLICE_S)
    except ExternalShutdownException:
        pass  # the context was shut down by someone else: the same ordered end follows


def output_not_written(node: Node, line: str, *, log: bool = True) -> None:
    """Say in one error line that ``node`` could not write an output; its program then exits
    with :data:`EXIT_OUTPUT_FAILED` (unless it fails worse).  The node goes on.  ``log=False``:
    the line was said already (the recorder's recording warns by itself)."""
    failures = getattr(node, _NOT_WRITTEN, None)
    if failures is None:
        failures = []
        setattr(node, _NOT_WRITTEN, failures)
    failures.append(line)
    if log:
        node.get_logger().error(line)


def run_node(prog: str, args: Sequence[str], make_node: Callable[[Context], N], executor_cls: Callable[..., Any], *,
             spin: Callable[[N, Any, float], None] = spin_once,
             done: Callable[[N], bool] | None = None,
             finish: Callable[[N], None] | None = None,
             status: Callable[[N], int] | None = None,
             errors: tuple[type[BaseException], ...] = (ValueError,),
             interrupt: bool = False,
             teardown_timeout: float | None = None) -> int:
    """Run the node ``make_node(context)`` until SIGINT/SIGTERM (or ``done(node)``); return the exit status.

    ``args`` are the program's arguments without its name (``--ros-args ...`` included).
    ``spin(node, executor, timeout)`` runs one slice of at most ``timeout`` s (default
    :func:`spin_once`); ``finish(node)`` is the node's ordered clean-up before it is
    destroyed (see the module docstring); ``errors`` are the exceptions of a node that
    cannot be built with its parameters (exit 2); ``status(node)`` is the exit status of a
    node that ended by itself (``done``; default 0).

    ``interrupt``: for a node program whose work is one long blocking call in its ``spin``
    (the experiment manager runs a whole sweep there), not callbacks of this node's
    executor: the first signal raises ``KeyboardInterrupt`` in that call, which unwinds it
    (its ``with`` blocks close what it opened) and ends the loop like a recorded signal.

    ``teardown_timeout``: for a program that exits as soon as this returns, the bound of its
    end in seconds (see the module docstring; None: unbounded).  It is armed only in the main
    thread, since it ends the whole process.
    """
    context = Context()
    with StopRequest(interrupt) as stop:
        try:
            # NO: the handlers above replace rclpy's (see the module docstring).
            rclpy.init(args=[prog, *args], context=context, signal_handler_options=SignalHandlerOptions.NO)
        except Exception as exc:  # noqa: BLE001 - rcl's bad-argument errors have no public type
            print(f"{prog}: invalid ROS arguments: {str(exc).splitlines()[0] if str(exc) else type(exc).__name__}",
                  file=sys.stderr)
            return 2
        node: N | None = None
        executor = None
        watchdog: _Watchdog | None = None
        status_fn, status = status, 0
        try:
            try:
                node = make_node(context)
            except errors as exc:
                print(f"{prog}: {exc}", file=sys.stderr)
                return 2
            except KeyboardInterrupt:  # interrupt mode: a signal while the node was being built
                return 0
            if not getattr(node, "passes_parameters_on", False):
                warn_unknown(node, args)
            executor = executor_cls(context=context)
            executor.add_node(node)
            try:
                spin_until_stopped(node, executor, stop, spin=spin, done=done)
            except KeyboardInterrupt:  # interrupt mode: the signal unwound the spin
                pass
            cancel_timers(node)
            watchdog = _Watchdog(teardown_timeout)  # from here on the end is bounded, if asked for
            if stop.requested and context.ok():
                node.get_logger().info(f"{stop.name}: shutting down")
            if finish is not None:
                try:
                    finish(node)
                except Exception as exc:  # noqa: BLE001 - report it, still destroy the node in order
                    node.get_logger().error(f"clean-up failed: {type(exc).__name__}: {exc}")
                    status = 1
            if not stop.requested and status == 0 and status_fn is not None:
                status = status_fn(node)
        finally:
            if executor is not None:
                executor.shutdown()
            if node is not None:
                node.destroy_node()
            context.try_shutdown()
            if watchdog is not None:
                watchdog.exit_next()
    # After destroy_node: a recorder's file is written there.
    if status == 0 and getattr(node, _NOT_WRITTEN, None):
        status = EXIT_OUTPUT_FAILED
    return status


class _Watchdog:
    """The bound of a program's end: ``faulthandler`` over its last words and teardown, then SIGALRM.

    Inert outside the main thread, with ``timeout`` None, or where ``faulthandler`` cannot
    write to the process's stderr (fd 2).
    """

    def __init__(self, timeout: float | None) -> None:
        self.timeout = timeout
        self.armed = False
        if timeout is None or threading.current_thread() is not threading.main_thread():
            return
        try:
            faulthandler.dump_traceback_later(FLUSH_TIMEOUT_S + timeout, exit=True, file=sys.__stderr__)
            self.armed = True
        except Exception:  # noqa: BLE001 - no stderr, no fd, no thread: the end is unbounded, as before
            pass

    def exit_next(self) -> None:
        """The teardown is over: the process must now exit within ``timeout`` s, or SIGALRM ends it."""
        if not self.armed:
            return
        faulthandler.cancel_dump_traceback_later()
        signal.signal(signal.SIGALRM, signal.SIG_DFL)
        signal.alarm(max(1, math.ceil(self.timeout)))
