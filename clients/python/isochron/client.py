"""The live services of one isochron namespace, from Python.

Every service is opened with the options the Rust processes use (``ipc-types/src/ports.rs``):
iceoryx2 refuses a port whose options differ from the service's.
"""

import ctypes
import os
import time
from typing import Iterator, Optional, Type, TypeVar

import iceoryx2 as iox2

from . import messages as m

T = TypeVar("T", bound=ctypes.Structure)

#: Environment variable naming the namespace (``ipc_types::service::NAMESPACE_ENV``).
NAMESPACE_ENV = "ISOCHRON_NAMESPACE"

#: Per topic: its service, message, history, subscriber buffer and most publishers, as the
#: registry (``ipc_types::service::SPECS``, ``isochronctl services``) says; the tests check it.
_TOPICS = {
    "state": ("robot/state", m.RobotState, 1, 1024, 1),
    "target": ("robot/target", m.PdTarget, 1, 1024, 1),
    "ticks": ("controller/ticks", m.TickRecord, 0, 1024, 1),
    "telemetry": ("telemetry", m.Telemetry, 1, 4, 4),
    "sim_command": ("sim/command", m.SimCommand, 0, 16, 4),
    "control_log": ("control/log", m.CommandRecord, 0, 64, 4),
    "manifest": ("controller/manifest", m.RunManifest, 1, 2, 4),
    "record_progress": ("recorder/progress", m.RecordProgress, 0, 16, 4),
}

#: The control service's clients and servers at most (the registry's ``control``).
CONTROL_CLIENTS, CONTROL_SERVERS = 8, 1


class IsochronError(Exception):
    """Base of this package's errors."""


class VersionMismatch(IsochronError):
    """A message of another layout version than this package's (:data:`messages.VERSION`)."""


class DaemonNotRunning(IsochronError):
    """No reply from isochrond within the timeout."""


class CommandRefused(IsochronError):
    """isochrond refused a command; ``message`` says why, ``telemetry`` is its status."""

    def __init__(self, message: str, telemetry: m.Telemetry):
        super().__init__(message)
        self.message = message
        self.telemetry = telemetry


def check_version(msg: ctypes.Structure) -> ctypes.Structure:
    """Returns ``msg``, or raises :class:`VersionMismatch` when its version is not ours."""
    if msg.version != m.VERSION:
        raise VersionMismatch(
            f"{type(msg).__name__} of layout version {msg.version}, this package reads {m.VERSION}: "
            "install the client of the same isochron version"
        )
    return msg


def _copy(sample, kind: Type[T]) -> T:
    out = kind()
    ctypes.memmove(ctypes.byref(out), sample.payload_ptr, ctypes.sizeof(kind))
    sample.delete()
    return out


class Subscription:
    """Every message of one service, in order; iterate it or call :meth:`receive`."""

    def __init__(self, port, kind: Type[T]):
        self._port = port
        self._kind = kind

    def receive(self) -> Optional[T]:
        """The oldest message waiting (version-checked), or None."""
        sample = self._port.receive()
        if sample is None:
            return None
        return check_version(_copy(sample, self._kind))

    def __iter__(self) -> Iterator[T]:
        while True:
            msg = self.receive()
            if msg is None:
                time.sleep(0.001)
                continue
            yield msg

    def take(self, count: int, timeout: float = 10.0) -> list:
        """The next ``count`` messages, or fewer if ``timeout`` seconds pass first."""
        out, end = [], time.monotonic() + timeout
        while len(out) < count and time.monotonic() < end:
            msg = self.receive()
            if msg is None:
                time.sleep(0.001)
            else:
                out.append(msg)
        return out


class Client:
    """One namespace's services: subscriptions and the controller's commands.

    ``namespace``: default ``$ISOCHRON_NAMESPACE``, else ``isochron``.
    """

    def __init__(self, namespace: Optional[str] = None, name: Optional[str] = None):
        iox2.set_log_level_from_env_or(iox2.LogLevel.Error)
        self.namespace = namespace or os.environ.get(NAMESPACE_ENV, "isochron")
        node_name = name or f"isochron-py-{os.getpid()}"
        self._node = (
            iox2.NodeBuilder.new()
            .name(iox2.NodeName.new(node_name))
            .signal_handling_mode(iox2.SignalHandlingMode.Disabled)
            .create(iox2.ServiceType.Ipc)
        )
        self._control = None

    def _service(self, name: str):
        return iox2.ServiceName.new(f"{self.namespace}/{name}")

    def subscribe(self, topic: str) -> Subscription:
        """A subscription to ``state``, ``target``, ``ticks``, ``telemetry``, ``sim_command``,
        ``control_log`` or ``manifest``."""
        if topic not in _TOPICS:
            raise ValueError(f"unknown topic {topic!r}; known: {', '.join(_TOPICS)}")
        service, kind, history, buffer, publishers = _TOPICS[topic]
        factory = (
            self._node.service_builder(self._service(service))
            .publish_subscribe(kind)
            .max_publishers(publishers)
            .max_subscribers(8)
            .history_size(history)
            .subscriber_max_buffer_size(buffer)
            .enable_safe_overflow(True)
            .open_or_create()
        )
        return Subscription(factory.subscriber_builder().create(), kind)

    def states(self) -> Subscription:
        """Robot states (500 Hz from the simulator)."""
        return self.subscribe("state")

    def targets(self) -> Subscription:
        """The controller's PD targets."""
        return self.subscribe("target")

    def ticks(self) -> Subscription:
        """The controller's tick records: latent, correction, observations, stage times."""
        return self.subscribe("ticks")

    def telemetry(self) -> Subscription:
        """The controller's status, once a second."""
        return self.subscribe("telemetry")

    def command(self, kind: str, value: float = 0.0, at: float = 0.0, timeout: float = 2.0) -> m.CommandReply:
        """Sends a command (a key of :data:`messages.CONTROL_KINDS`) and waits for the answer.

        A daemon that is starting is waited for, up to ``timeout``: a request sent before its
        server exists would never be answered. Raises :class:`CommandRefused` when the
        controller refuses it and :class:`DaemonNotRunning` when nobody answers within
        ``timeout`` seconds.
        """
        if kind not in m.CONTROL_KINDS:
            raise ValueError(f"unknown command {kind!r}; known: {', '.join(m.CONTROL_KINDS)}")
        if self._control is None:
            self._control_factory = (
                self._node.service_builder(self._service("control"))
                .request_response(m.ControlCommand, m.CommandReply)
                .max_clients(CONTROL_CLIENTS)
                .max_servers(CONTROL_SERVERS)
                .open_or_create()
            )
            self._control = self._control_factory.client_builder().create()
        end = time.monotonic() + timeout
        while self._control_factory.dynamic_config.number_of_servers == 0 and time.monotonic() < end:
            time.sleep(0.01)
        cmd = m.ControlCommand(version=m.VERSION, kind=m.CONTROL_KINDS[kind], value=value, at=at)
        pending = self._control.send_copy(cmd)
        while time.monotonic() < end:
            response = pending.receive()
            if response is not None:
                reply = check_version(_copy(response, m.CommandReply))
                if reply.accepted != 1:
                    raise CommandRefused(m.text(reply.message), reply.telemetry)
                return reply
            time.sleep(0.002)
        raise DaemonNotRunning(
            f"isochrond is not running: no reply on '{self.namespace}/control' within {timeout:.1f} s "
            f"(namespace from ${NAMESPACE_ENV})"
        )

    def status(self, timeout: float = 2.0) -> m.Telemetry:
        """The controller's status now. A daemon that has just started has no snapshot from its
        loop yet (every figure zero): that is waited for too, up to ``timeout``."""
        end = time.monotonic() + timeout
        while True:
            t = self.command("status", timeout=max(end - time.monotonic(), 0.05)).telemetry
            if t.ticks > 0 or time.monotonic() >= end:
                return t
            time.sleep(0.02)
