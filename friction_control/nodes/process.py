"""A node's process: ``main_for`` (init, spin, teardown), Ctrl-C, and a bounded teardown.

Every node runs on rclpy's ``EventsExecutor``; this module holds what its quirks in rclpy 7.1
require (a finite spin timeout, a skipped failed event, the two-argument callback adapter) and
the watchdog that ends a teardown hung in native code.
"""
from __future__ import annotations

import contextlib
import faulthandler
import inspect
import signal
import sys
from typing import Any, Callable, Iterator

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.experimental import EventsExecutor
from rclpy.node import Node

from friction_control.nodes.node_parameters import ConfigurationError

SPIN_TIMEOUT_S = 1.0
"""Longest single wait of a node's executor (timers and messages wake it earlier)."""


SHUTDOWN_WATCHDOG_S = 8.0
"""Longest teardown (executor shutdown, node destruction, rclpy shutdown) before the process
dumps every thread's stack to stderr and exits 1 (:mod:`faulthandler`, which needs no GIL)."""
WATCHDOG_MARKER = 'Timeout ('
"""How :mod:`faulthandler` starts its dump in the node's log."""

MAX_EXECUTOR_ERRORS_IN_A_ROW = 50
"""Executor errors tolerated back to back before :func:`spin_until_shutdown` gives up."""


def spin_until_shutdown(node: Node) -> None:
    """Spin ``node`` with an ``EventsExecutor`` until the context shuts down (Ctrl-C, SIGTERM).

    rclpy 7.1's ``EventsExecutor.spin()`` busy-loops and never fires timers, so it is spun
    with a finite timeout (:data:`SPIN_TIMEOUT_S`) instead. The executor handles SIGINT and
    SIGTERM itself: either stops the spin and shuts the context down.

    A ``RuntimeError`` out of one event (rclpy 7.1.6's executor has been seen to fail a
    dispatch with "Unable to convert call argument '0' to Python object", once in many runs)
    is logged and that event skipped, rather than killing the node: the loop's stamp logic
    already copes with a lost message. Only :data:`MAX_EXECUTOR_ERRORS_IN_A_ROW` failures back
    to back end the spin with the error.
    """
    executor = EventsExecutor(context=node.context)
    executor.add_node(node)
    failures = 0
    try:
        while node.context.ok():
            try:
                executor.spin_once(timeout_sec=SPIN_TIMEOUT_S)
                failures = 0
            except RuntimeError as exc:
                if not node.context.ok():
                    break
                failures += 1
                node.get_logger().error(f'executor error, event skipped ({failures} in a row): '
                                        f'{exc}')
                if failures >= MAX_EXECUTOR_ERRORS_IN_A_ROW:
                    raise
    finally:
        with shutdown_watchdog():
            executor.shutdown()


@contextlib.contextmanager
def shutdown_watchdog() -> Iterator[None]:
    """Bound a teardown: if the block takes :data:`SHUTDOWN_WATCHDOG_S`, dump all stacks and
    exit 1.

    A teardown that hangs in native code (seen once in many runs, a plant that ignored
    SIGINT and SIGTERM after its run on a lossy two-host link) then says where it hung and
    ends, instead of waiting for SIGKILL.
    """
    faulthandler.dump_traceback_later(SHUTDOWN_WATCHDOG_S, exit=True)
    try:
        yield
    finally:
        faulthandler.cancel_dump_traceback_later()


class WithMessageInfo:
    """A subscription callback receiving ``(message, message_info)`` under every executor.

    rclpy gives a callback of two parameters the message info too; its Python executors call
    it with two arguments, but rclpy 7.1.6's ``EventsExecutor`` passes the pair as one tuple
    (and a plain two-parameter function then fails with ``SystemError: null argument to
    internal routine``). This adapter declares two parameters and accepts both calls.
    """

    __signature__ = inspect.Signature([
        inspect.Parameter('msg', inspect.Parameter.POSITIONAL_ONLY),
        inspect.Parameter('info', inspect.Parameter.POSITIONAL_ONLY)])

    def __init__(self, callback: Callable[[Any, dict[str, Any]], None]) -> None:
        self._callback = callback

    def __call__(self, *args: Any) -> None:
        msg, info = args if len(args) == 2 else args[0]
        self._callback(msg, info)


def defer_sigint() -> list[int]:
    """Make SIGINT stop the node between callbacks instead of raising ``KeyboardInterrupt``
    inside one; the signals seen before rclpy's handler is installed (a list to test).

    ``rclpy.init`` installs a handler that shuts the context down (the spin then ends with
    ``ExternalShutdownException`` between callbacks) and chains to the Python handler found.
    Python's default one raises ``KeyboardInterrupt`` at whatever bytecode runs: once in the
    middle of the recorder flushing a chunk, which was lost from the bag (52 samples). This
    handler only notes the signal. Call it in the main thread, before ``rclpy.init``.
    """
    seen: list[int] = []
    signal.signal(signal.SIGINT, lambda signum, frame: seen.append(signum))
    return seen


def main_for(factory: Callable[[], Node], args: list[str] | None = None, *,
             defer_interrupt: bool = False) -> int:
    """Jazzy-style ``main``: init, spin until Ctrl-C or shutdown, destroy, try_shutdown.

    The node is spun by rclpy's ``EventsExecutor`` (C++, Jazzy's experimental one), which
    costs a fraction of the ``SingleThreadedExecutor``'s Python work per callback; that
    overhead, besides DDS, bounds the lockstep rate (``bench``). Two limits of it in rclpy 7.1
    shape this: its ``spin()`` (an infinite wait) busy-loops and never fires timers, so it is
    spun with a finite timeout (:data:`SPIN_TIMEOUT_S`); and timers on a sim-time clock fire
    late and irregularly under it. No node has one: the plant's timers are steady, the
    realtime reference's is on the node clock without sim time, and in lockstep the reference
    is driven by ``/clock`` messages and the controller by its inputs, not by timers.

    A node that cannot be configured (a parameter of the wrong type, out of range or
    inconsistent with the others) prints why and returns 2 instead of a traceback; a node
    whose own thread failed (its ``failure`` says why; it shut the context down) returns 1.

    ``defer_interrupt`` (the recorder's): Ctrl-C stops the node between callbacks, never
    inside one (:func:`defer_sigint`). The other nodes keep Python's handler: the full
    teardown that follows a deferred Ctrl-C met a hang in rcl's node destruction in one of
    four runs of a restarted controller (a peer had been SIGKILLed), which the
    ``KeyboardInterrupt`` path, cutting that teardown short, did not.
    """
    interrupted = defer_sigint() if defer_interrupt else []
    try:
        rclpy.init(args=args)
    except Exception as exc:  # rcl reports a malformed --params-file here
        print(f'error: cannot initialise ROS 2: {exc}', file=sys.stderr)
        return 2
    node = None
    code = 0
    try:
        if interrupted:  # before rclpy's handler was there to shut the context down
            return 0
        node = factory()
        spin_until_shutdown(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except ConfigurationError as exc:
        print(f'error: {exc}', file=sys.stderr)
        code = 2
    except Exception:
        if rclpy.ok():
            raise
        # Ctrl-C while the node was being built: rclpy shut the context down under it.
    finally:
        with shutdown_watchdog():
            if node is not None:
                if getattr(node, 'failure', None):  # a node thread failed, shut the context
                    print(f'error: {node.failure}', file=sys.stderr)
                    code = 1
                node.destroy_node()
            rclpy.try_shutdown()
    return code
