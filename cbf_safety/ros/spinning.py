"""How every cbf_safety node runs: its Node class, its DDS transport, signals and spinning."""

from __future__ import annotations

import contextlib
import math
import os
import signal
import sys
import tempfile
import time
from typing import Any, Iterator, Sequence

import rclpy
from rclpy.event_handler import PublisherEventCallbacks
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

from cbf_safety.core.errors import CbfSafetyError, ConfigError, one_line
from cbf_safety.ros import node_parameters
from cbf_safety.ros.interface import EXIT_BAD_INPUT
from cbf_safety.ros.scheduling import use_ordinary_scheduling


class CbfNode(Node):
    """A Node whose publishers have no default QoS-event handlers.

    rclpy gives every publisher handlers for incompatible-QoS and incompatible-type events,
    and its executor adds each to the wait set it rebuilds on every spin: measured here, 5
    publishers, 4 subscriptions and a 500 Hz timer took 544 µs of CPU per tick with them,
    376 µs without; in the live pipeline the filter's CPU per command went from 3.2 to 2.3 ms.
    A subscriber that asks for an incompatible QoS still gets its own warning from its side;
    the subscriptions here keep theirs (a user's publisher, e.g. a robot driver's
    best-effort ``/joint_states``, may be the incompatible one; dropping theirs measured no
    gain).
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        """Create the node (``Node.__init__``); :meth:`log_throttled` starts with no site."""
        super().__init__(*args, **kwargs)
        self._log_due: dict[tuple[Any, int], float] = {}  # call site -> next time it may log

    def log_throttled(self, period_s: float, level: str, message: str) -> None:
        """Log at ``level`` at most once per ``period_s`` s from the calling line.

        ``level`` is ``'info'``, ``'warn'`` or ``'error'``: rclpy's ``throttle_duration_sec``,
        cheaply.

        rclpy's own throttle finds its call site with ``inspect`` on every call, reading the
        source file, also when it then logs nothing: 392 µs per suppressed call measured here,
        close to the safety filter's whole step (about 500 µs), in every cycle that is not
        optimal, i.e. when the machine is already short of time. Here the site is the
        caller's code object and line (``sys._getframe``), the clock the monotonic one.
        """
        caller = sys._getframe(1)
        site = (caller.f_code, caller.f_lineno)
        now = time.monotonic()
        if now < self._log_due.get(site, -math.inf):
            return
        self._log_due[site] = now + period_s
        # One line per severity: rclpy refuses a line that logs at another one than before.
        if level == 'error':
            self.get_logger().error(message)
        elif level == 'warn':
            self.get_logger().warning(message)
        else:
            self.get_logger().info(message)

    def create_publisher(self, *args: Any, event_callbacks: Any = None, **kwargs: Any) -> Any:
        """Create a publisher (``Node.create_publisher``) without default event handlers."""
        if event_callbacks is None:
            event_callbacks = PublisherEventCallbacks(use_default_callbacks=False)
        return super().create_publisher(*args, event_callbacks=event_callbacks, **kwargs)


SPIN_WAKE_S = 0.1


FASTDDS_RMWS = ('rmw_fastrtps_cpp', 'rmw_fastrtps_dynamic_cpp')
"""The RMW implementations that are Fast DDS (Jazzy's default, used when none is set)."""

LOCALHOST_UDP_PROFILE = """<?xml version="1.0" encoding="UTF-8"?>
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>cbf_safety_loopback</transport_id>
        <type>UDPv4</type>
        <interfaceWhiteList><address>127.0.0.1</address></interfaceWhiteList>
        <maxInitialPeersRange>32</maxInitialPeersRange>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="cbf_safety_localhost_udp" is_default_profile="true">
      <rtps>
        <useBuiltinTransports>false</useBuiltinTransports>
        <userTransports><transport_id>cbf_safety_loopback</transport_id></userTransports>
        <builtin>
          <metatrafficUnicastLocatorList>
            <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
          </metatrafficUnicastLocatorList>
          <initialPeersList>
            <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
          </initialPeersList>
        </builtin>
      </rtps>
    </participant>
  </profiles>
</dds>
"""
"""Fast DDS participant profile: ``LOCALHOST`` discovery (unicast to 127.0.0.1, no
multicast, up to 32 participants) over UDPv4 on the loopback interface, no shared memory."""


@contextlib.contextmanager
def udp_transport() -> Iterator[None]:
    """Keep the node's Fast DDS participant off the shared-memory transport (a context).

    Fast DDS 2.14 (Jazzy) sends to a reader in another process on the same host through
    shared memory, into a port guarded by a mutex in the shared segment. A reader process
    killed while it holds that mutex (SIGKILL, a crash) leaves it locked, and a writer
    sending there waits in ``publish()`` for the 1 s lock timeout Fast DDS builds Boost with
    (``BOOST_INTERPROCESS_TIMEOUT_WHEN_LOCKING_DURATION_MS``), holding its writer for every
    other reader too, and again for the next sample. Measured with ``robot_driver_sim``
    SIGKILLed while commands flow: after 5 of 60 kills the safety filter's
    ``/joint_command`` publish blocked 1.0 s (once 1.0 s, then 2.0 s more), its main thread
    in ``SharedMemManager::Port::try_push`` > ``interprocess_mutex::lock`` (py-spy); with
    UDPv4 only, after none of 80. A 2-node rclpy publisher (1 kHz): 2 of 30 subscriber
    kills, none over UDP, which costs 0.08 ms a hop (median 0.64 to 0.72 ms at 125 Hz).

    So, before ``rclpy.init`` and until the node (and its participant) exists: under
    ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` (or ``ROS_LOCALHOST_ONLY=1``), for which
    rmw_fastrtps adds the shared-memory transport itself, the same discovery comes from
    :data:`LOCALHOST_UDP_PROFILE` (a temporary file, ``FASTRTPS_DEFAULT_PROFILES_FILE``)
    and the range is set to ``SYSTEM_DEFAULT`` so that rmw_fastrtps takes the profile;
    otherwise ``FASTDDS_BUILTIN_TRANSPORTS=UDPv4``. Nothing changes under another RMW,
    with a Fast DDS profile file of one's own, with ``FASTDDS_BUILTIN_TRANSPORTS`` already
    set (``DEFAULT`` brings shared memory back) or with ``ROS_STATIC_PEERS`` (LOCALHOST).
    """
    env = os.environ
    profile: str | None = None
    if (env.get('RMW_IMPLEMENTATION') or FASTDDS_RMWS[0]) in FASTDDS_RMWS and not any(
            env.get(name) for name in ('FASTRTPS_DEFAULT_PROFILES_FILE',
                                       'FASTDDS_DEFAULT_PROFILES_FILE',
                                       'FASTDDS_BUILTIN_TRANSPORTS')):
        localhost = (env.get('ROS_AUTOMATIC_DISCOVERY_RANGE') == 'LOCALHOST'
                     or not env.get('ROS_AUTOMATIC_DISCOVERY_RANGE')
                     and env.get('ROS_LOCALHOST_ONLY') == '1')
        if not localhost:
            env['FASTDDS_BUILTIN_TRANSPORTS'] = 'UDPv4'
        elif not env.get('ROS_STATIC_PEERS'):
            with tempfile.NamedTemporaryFile('w', prefix='cbf_safety_fastdds_', suffix='.xml',
                                             delete=False) as handle:
                handle.write(LOCALHOST_UDP_PROFILE)
            profile = handle.name
            env['FASTRTPS_DEFAULT_PROFILES_FILE'] = profile
            env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'SYSTEM_DEFAULT'
            env.pop('ROS_LOCALHOST_ONLY', None)
    try:
        yield
    finally:
        if profile is not None:  # read when the participant was made
            with contextlib.suppress(OSError):
                os.remove(profile)


class ShutdownRequest:
    """Notes SIGINT/SIGTERM without interrupting a callback; install before ``rclpy.init``.

    The nodes run without rclpy's own signal handler (``SignalHandlerOptions.NO``): that one
    shuts the context down the moment the signal arrives, so a callback running then (a
    tracker publishing its estimate) fails to publish, and the EventsExecutor logs that as
    FATAL with a traceback. With Python's default SIGINT handler a ``KeyboardInterrupt``
    would be raised wherever the interpreter happens to be, e.g. halfway through writing a
    bag. The handler installed here only records that a shutdown was asked for; the spin
    loop sees it within :data:`SPIN_WAKE_S`, and the nodes are destroyed before the context
    is shut down.
    """

    def __init__(self) -> None:
        self.requested = False

    @classmethod
    def install(cls) -> 'ShutdownRequest':
        """Install the handler for SIGINT and SIGTERM (main thread, before rclpy.init)."""
        request = cls()

        def note(_signum: int, _frame: Any) -> None:
            request.requested = True

        signal.signal(signal.SIGINT, note)
        signal.signal(signal.SIGTERM, note)
        return request


def create_node(node_class: type[Node], name: str) -> Node | None:
    """Build a node; on a start-up problem log one line and return None (no traceback).

    A start-up problem is a refused parameter, a URDF that does not load, an unknown frame,
    an unreadable bag: :class:`CbfSafetyError` or ``ValueError`` raised while constructing.
    A node refused after ``Node.__init__`` already holds its rcl node (and publishers,
    timers): it is destroyed here, at once, its entities first (rclpy's own ``destroy_node``
    does so against a possible hang). Left to the garbage collector, it would go at
    interpreter exit, after the context's shutdown; before this, 1 refused start of about 60
    never exited (9 refusals starting at once on one domain), none of 360 since.
    """
    node = node_class.__new__(node_class)
    try:
        node.__init__()
    except BaseException as err:
        _destroy_partial(node)
        if not isinstance(err, (CbfSafetyError, ValueError)):
            raise
        rclpy.logging.get_logger(name).fatal(one_line(err))
        return None
    return node


def _destroy_partial(node: Node) -> None:
    """Destroy a node whose constructor raised, if ``Node.__init__`` got as far as its rcl node."""
    if getattr(node, '_type_description_service', None) is None:
        return  # raised before (or inside) Node.__init__: rclpy cleaned up what it made
    with contextlib.suppress(Exception):
        node.destroy_node()


EXECUTORS = ('events', 'single')
"""The executors a node process can run on (``CBF_SAFETY_EXECUTOR``), the default first."""


def executor_choice() -> str:
    """Return the executor asked for by ``CBF_SAFETY_EXECUTOR`` (default ``events``).

    Raises:
        ConfigError: Not one of :data:`EXECUTORS`.
    """
    choice = os.environ.get('CBF_SAFETY_EXECUTOR', '').strip() or EXECUTORS[0]
    if choice not in EXECUTORS:
        raise ConfigError(f'CBF_SAFETY_EXECUTOR must be one of {", ".join(EXECUTORS)}, '
                          f'got {choice!r}')
    return choice


def _executor(choice: str, context: Any) -> Any:
    """Build the executor: rclpy's EventsExecutor, or its SingleThreadedExecutor.

    The EventsExecutor waits on the middleware's events instead of rebuilding a wait set on
    every wake-up: measured here, a 500 Hz timer costs 80 µs of CPU per tick with it and
    450 µs with the SingleThreadedExecutor. In this rclpy its ``spin()`` (and a
    ``spin_once()`` without a timeout) waits until ``time_point::max()``, which overflows:
    the loop then spins at 100 % and timers never fire. Waits of at most
    :data:`SPIN_WAKE_S`, as :func:`spin_nodes` makes them, are unaffected.
    """
    if choice == 'events':
        from rclpy.experimental import EventsExecutor
        return EventsExecutor(context=context)
    return SingleThreadedExecutor(context=context)


def spin_node(node_class: type, name: str, args: list[str] | None = None) -> int:
    """Run one node (:func:`spin_nodes`) and return the process exit status."""
    return spin_nodes([(node_class, name)], args)


def spin_nodes(nodes: Sequence[tuple[type, str]], args: list[str] | None = None) -> int:
    """Run nodes in this process on one executor until SIGINT/SIGTERM; return the exit status.

    ``rclpy.init``, build each node (a bad parameter at start: one FATAL line, exit 2; the
    nodes built so far are destroyed), spin them all on one executor
    (:func:`executor_choice`), and always destroy them and ``try_shutdown``. A callback cut
    short by the shutdown it raced with is not an error; a node that sets ``failure`` (and
    shuts the context down) ends the process with its ``failure_status`` (default 1). A
    SIGINT/SIGTERM that arrives while a node is being built ends it there, exit 0: before
    ``rclpy.init`` rclpy would not see it (the node would spin until SIGKILLed), after it
    the set-up fails on a context that
    is gone.

    Args:
        nodes: ``(node class, name)`` per node, built in this order.
        args: the process's arguments (default ``sys.argv``), ``--ros-args`` included: a
            parameter file's node sections and ``-p node:name:=value`` rules reach each node
            by its name.
    """
    node_parameters.COMMAND_LINE = list(sys.argv if args is None else args)
    shutdown = ShutdownRequest.install()
    try:
        choice = executor_choice()
    except ConfigError as err:
        rclpy.logging.get_logger(nodes[0][1]).fatal(one_line(err))
        return EXIT_BAD_INPUT
    built: list[Node] = []
    with udp_transport():
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
        for node_class, name in nodes:
            try:
                node = create_node(node_class, name)
            except Exception:
                if not shutdown.requested:
                    _destroy(built)
                    raise
                node = None  # stopped while starting: its context went away under the set-up
            if node is not None:
                built.append(node)  # destroyed in any case (a recorder closes its bag)
            if node is None or shutdown.requested:
                break
    if shutdown.requested or len(built) < len(nodes):
        # SIGINT/SIGTERM while starting (before rclpy could act on it), or a refused start.
        use_ordinary_scheduling()
        _destroy(built)
        rclpy.try_shutdown()
        _ignore_stop_signals()
        return 0 if shutdown.requested else EXIT_BAD_INPUT
    context = built[0].context
    executor = _executor(choice, context)
    for node in built:
        executor.add_node(node)
    try:
        # rclpy.spin() waits until rclpy's signal handler wakes it, which was lost in about
        # 1 of 10 SIGINTs here (the node then idled until SIGKILL): waits of at most
        # SPIN_WAKE_S let the flag set by ShutdownRequest end the loop regardless.
        while context.ok() and not shutdown.requested:
            executor.spin_once(timeout_sec=SPIN_WAKE_S)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception:
        if not shutdown.requested and context.ok():
            raise
    finally:
        use_ordinary_scheduling()  # real time was for the loop, not for tearing down
        executor.shutdown()
        _destroy(built)
        rclpy.try_shutdown()
        _ignore_stop_signals()
    failed = [node for node in built if getattr(node, 'failure', False)]
    return int(getattr(failed[0], 'failure_status', 1)) if failed else 0


def _ignore_stop_signals() -> None:
    """Ignore SIGINT and SIGTERM from here on: the process is ending anyway.

    A terminal's Ctrl-C reaches every process of its group, and ``ros2 launch`` sends its own
    SIGINT right after: a node gets two. Python puts its default disposition back when the
    interpreter finalises, so a second signal in those last moments (Pinocchio and rclpy
    tear down for up to half a second) killed the node with status -2 instead of its own
    0 (measured: 8 of 10 double SIGINTs 10-500 ms apart). An ignored signal stays ignored.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)


def _destroy(nodes: list[Node]) -> None:
    for node in nodes:
        node.destroy_node()
