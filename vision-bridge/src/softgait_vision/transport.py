"""Publishing and receiving poses over iceoryx2 shared memory.

`PosePublisher` is what a user's own vision code needs::

    from softgait_vision import PosePublisher
    publisher = PosePublisher()                 # service "softgait/pose"
    publisher.publish(x, y, theta, quality=0.9)  # stamps time.monotonic_ns() unless given

Each `publish` loans a sample in shared memory, writes the fields in place (zero-copy), sends it
and then notifies the event service of the same name so that a sleeping subscriber wakes.
"""

from __future__ import annotations

import atexit
import ctypes
import math
import signal
import threading
import time
import weakref
from dataclasses import dataclass
from pathlib import Path
from types import FrameType, TracebackType
from typing import Any, Self

import iceoryx2 as iox2

from .pose import DEFAULT_SERVICE, FLAG_VALID, SERVICE_SETTINGS, Pose


class PoseTransportError(RuntimeError):
    """Setting up or using the pose service failed; the message names the step and the service."""


class PublisherSlotsFull(PoseTransportError):
    """Every publisher slot of the pose service is taken: nothing this process sends would arrive.

    A runtime condition, not a bad argument: the commands exit 1 with this message.
    """


def _fail(what: str, service: str, error: BaseException) -> PoseTransportError:
    return PoseTransportError(f"iceoryx2: cannot {what} on service {service!r}: {error!r}")


class Shutdown(SystemExit):
    """Raised in the main thread on SIGTERM so that `with` blocks and `finally` clauses run."""


def install_termination_handler() -> None:
    """Make SIGTERM raise `Shutdown` (SIGINT already raises KeyboardInterrupt).

    Python's default SIGTERM kills the process without unwinding, which leaves a dead iceoryx2
    node behind. iceoryx2's own handler is disabled on every node here (it would swallow
    SIGTERM), so this one does the job. Only in the main thread, and only if nobody else installed
    a handler.
    """
    if threading.current_thread() is not threading.main_thread():
        return
    if signal.getsignal(signal.SIGTERM) is not signal.SIG_DFL:
        return

    def on_sigterm(signum: int, frame: FrameType | None) -> None:
        raise Shutdown(128 + signum)

    signal.signal(signal.SIGTERM, on_sigterm)


def _create_node(
    service: str, iceoryx2_config: str | Path | None, node_name: str
) -> tuple[Any, Any]:
    try:
        service_name = iox2.ServiceName.new(service)
    except Exception as e:
        raise PoseTransportError(f"invalid pose service name {service!r}: {e!r}") from None
    try:
        name = iox2.NodeName.new(node_name)
    except Exception as e:
        raise PoseTransportError(f"invalid iceoryx2 node name {node_name!r}: {e!r}") from None
    builder = (
        iox2.NodeBuilder.new().name(name).signal_handling_mode(iox2.SignalHandlingMode.Disabled)
    )
    if iceoryx2_config is None:
        # The defaults given explicitly, as the daemon does: iceoryx2's own lookup depends on
        # the current directory and warns "No config file was loaded" when it finds none.
        builder = builder.config(iox2.config.default())
    else:
        path = Path(iceoryx2_config)
        if not path.is_file():
            raise PoseTransportError(f"cannot load iceoryx2 config {path}: no such file")
        try:
            config = iox2.config.from_file(iox2.FilePath.new(str(path)))
        except Exception as e:
            raise PoseTransportError(f"cannot load iceoryx2 config {path}: {e!r}") from None
        builder = builder.config(config)
    try:
        node = builder.create(iox2.ServiceType.Ipc)
    except Exception as e:
        raise _fail("create a node", service, e) from None
    return node, service_name


def _open_services(node: Any, service_name: Any, service: str) -> tuple[Any, Any]:
    s = SERVICE_SETTINGS
    try:
        pubsub = (
            node.service_builder(service_name)
            .publish_subscribe(Pose)
            .subscriber_max_buffer_size(s.subscriber_max_buffer_size)
            .history_size(s.history_size)
            .max_publishers(s.max_publishers)
            .max_subscribers(s.max_subscribers)
            .max_nodes(s.max_nodes)
            .open_or_create()
        )
    except Exception as e:
        raise _fail("open the publish-subscribe service", service, e) from None
    try:
        event = (
            node.service_builder(service_name)
            .event()
            .max_notifiers(s.max_notifiers)
            .max_listeners(s.max_listeners)
            .max_nodes(s.max_nodes)
            .open_or_create()
        )
    except Exception as e:
        raise _fail("open the event service", service, e) from None
    return pubsub, event


def cleanup_dead_nodes(node: Any) -> int:
    """Removes the resources of dead iceoryx2 nodes (processes killed by SIGKILL); returns how many.

    iceoryx2 never reports a dead node by itself: its ports stay registered until someone cleans.
    """
    state = node.try_cleanup_dead_nodes()
    return int(getattr(state, "cleanups", 0) or 0)


_open_ports: weakref.WeakSet[_Port] = weakref.WeakSet()


@atexit.register
def _close_all() -> None:
    for port in list(_open_ports):
        port.close()


class _Port:
    """A node with the pose services; closes (deletes) iceoryx2 objects in a safe order."""

    def __init__(self, service: str, iceoryx2_config: str | Path | None, node_name: str) -> None:
        self.service = service
        self._objects: list[Any] = []
        self._node, service_name = _create_node(service, iceoryx2_config, node_name)
        self.dead_nodes_removed = cleanup_dead_nodes(self._node)
        self._pubsub, self._event = _open_services(self._node, service_name, service)
        _open_ports.add(self)

    def _own(self, obj: Any) -> Any:
        self._objects.append(obj)
        return obj

    def close(self) -> None:
        """Releases the ports and the node now (also done at exit)."""
        objects = [*reversed(self._objects), self._event, self._pubsub, self._node]
        self._objects = []
        self._event = self._pubsub = self._node = None
        for obj in objects:
            if obj is not None and hasattr(obj, "delete"):
                try:
                    obj.delete()
                except Exception:
                    pass
        _open_ports.discard(self)

    @property
    def closed(self) -> bool:
        return self._node is None

    def _check_open(self) -> None:
        if self._node is None:
            raise PoseTransportError(f"the pose port on {self.service!r} is closed")

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


class PosePublisher(_Port):
    """Publishes robot poses; the three-line API for users' own vision code.

    service: iceoryx2 service name (the daemon's `pose.service`); iceoryx2_config: the iceoryx2
    config file both sides must share (None: iceoryx2's built-in defaults, as the daemon's side
    without `pose.iceoryx2_config`); source_id: a number that tells cameras apart;
    handle_sigterm: make SIGTERM unwind so that the node is removed on exit.
    """

    def __init__(
        self,
        service: str = DEFAULT_SERVICE,
        iceoryx2_config: str | Path | None = None,
        *,
        node_name: str = "softgait-vision",
        source_id: int = 0,
        handle_sigterm: bool = True,
    ) -> None:
        if not 0 <= source_id < 2**32:
            raise ValueError(f"source_id must be in 0..2^32-1, got {source_id}")
        if handle_sigterm:
            install_termination_handler()
        super().__init__(service, iceoryx2_config, node_name)
        try:
            self._publisher = self._own(self._pubsub.publisher_builder().create())
        except Exception as e:
            if "ExceedsMaxSupportedPublishers" in repr(e):
                error: PoseTransportError = self._slots_full(e)
            else:
                error = _fail("create a publisher", service, e)
            self.close()
            raise error from None
        try:
            self._notifier = self._own(self._event.notifier_builder().create())
        except Exception as e:
            self.close()
            raise _fail("create a notifier", service, e) from None
        self.source_id = source_id
        self.sequence = 0

    def _slots_full(self, error: BaseException) -> PublisherSlotsFull:
        try:
            limit = int(self._pubsub.static_config.max_publishers)
            taken = int(self._pubsub.dynamic_config.number_of_publishers)
        except Exception:  # only for the message: the service is usable enough to say this much
            limit = taken = -1
        return PublisherSlotsFull(
            f"iceoryx2: cannot publish on service {self.service!r}: all {limit} publisher "
            f"slots are taken ({taken} publishers connected, the service's max_publishers is "
            f"{limit}); another camera or tool already publishes there ({error!r})"
        )

    def publish(
        self,
        x: float,
        y: float,
        theta: float,
        *,
        quality: float = 1.0,
        capture_ns: int | None = None,
        valid: bool = True,
        flags: int = 0,
        sequence: int | None = None,
    ) -> Pose:
        """Publishes one pose (theta in radians); returns a copy of what was sent.

        capture_ns: when the frame was captured (`time.monotonic_ns()`, the default is now).
        valid=False publishes "camera alive, robot not found". sequence: the camera's frame
        number (default: one more than the last), so that dropped frames show as gaps.
        """
        self._check_open()
        now = time.monotonic_ns()
        seq = self.sequence if sequence is None else sequence
        try:
            sample = self._publisher.loan_uninit()
        except Exception as e:
            raise _fail("loan a sample", self.service, e) from None
        # Written in place in shared memory: the zero-copy path.
        pose = sample.payload().contents
        pose.capture_ns = now if capture_ns is None else capture_ns
        pose.sequence = seq
        pose.x = x
        pose.y = y
        pose.theta = theta
        pose.quality = quality
        pose.flags = (flags | FLAG_VALID) if valid else (flags & ~FLAG_VALID)
        pose.source_id = self.source_id
        pose.reserved = 0
        pose.publish_ns = time.monotonic_ns()
        sent: Pose = pose.copy()  # iceoryx2's payload is untyped
        try:
            sample.assume_init().send()
        except Exception as e:
            raise _fail("send a pose", self.service, e) from None
        try:
            self._notifier.notify()
        except Exception as e:
            raise _fail("notify the subscribers", self.service, e) from None
        self.sequence = seq + 1
        return sent

    def subscriber_count(self) -> int:
        self._check_open()
        return int(self._pubsub.dynamic_config.number_of_subscribers)

    def wait_for_subscriber(self, timeout_s: float) -> bool:
        """Waits until at least one subscriber is connected; True if one is."""
        deadline = time.monotonic() + timeout_s
        while self.subscriber_count() == 0:
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.005)
        return True


@dataclass
class Received:
    """A pose copied out of shared memory, with when it was taken."""

    pose: Pose
    receive_ns: int

    @property
    def latency_ns(self) -> int:
        """Publish to receive."""
        return self.receive_ns - self.pose.publish_ns

    @property
    def age_ns(self) -> int:
        """Capture to receive."""
        return self.receive_ns - self.pose.capture_ns


class PoseSubscriber(_Port):
    """Receives poses in Python (`softgait-vision echo`, tests). The daemon uses the Rust one."""

    def __init__(
        self,
        service: str = DEFAULT_SERVICE,
        iceoryx2_config: str | Path | None = None,
        *,
        node_name: str = "softgait-vision-echo",
        handle_sigterm: bool = True,
    ) -> None:
        if handle_sigterm:
            install_termination_handler()
        super().__init__(service, iceoryx2_config, node_name)
        try:
            self._subscriber = self._own(
                self._pubsub.subscriber_builder()
                .buffer_size(SERVICE_SETTINGS.subscriber_max_buffer_size)
                .create()
            )
        except Exception as e:
            self.close()
            raise _fail("create a subscriber", service, e) from None
        try:
            self._listener = self._own(self._event.listener_builder().create())
        except Exception as e:
            self.close()
            raise _fail("create a listener", service, e) from None

    def drain(self) -> list[Received]:
        """Every pending pose, oldest first, without blocking."""
        self._check_open()
        out: list[Received] = []
        while True:
            try:
                sample = self._subscriber.receive()
            except Exception as e:
                raise _fail("receive a pose", self.service, e) from None
            if sample is None:
                break
            now = time.monotonic_ns()
            pose = Pose.from_buffer_copy(sample.payload().contents)
            sample.delete()
            out.append(Received(pose, now))
        try:
            self._listener.try_wait()
        except Exception as e:
            raise _fail("reset the listener", self.service, e) from None
        return out

    def wait(self, timeout_s: float) -> bool:
        """Sleeps until a publisher notifies or the timeout passes; True when woken."""
        self._check_open()
        if not (timeout_s >= 0 and math.isfinite(timeout_s)):
            raise ValueError(f"timeout must be a finite number of seconds >= 0, got {timeout_s}")
        try:
            events = self._listener.timed_wait(iox2.Duration.from_secs_f64(timeout_s))
        except Exception as e:
            raise _fail("wait for a pose", self.service, e) from None
        return len(events) > 0

    def receive(self, timeout_s: float) -> list[Received]:
        """Waits up to timeout_s for poses and returns those pending (maybe none)."""
        got = self.drain()
        if got:
            return got
        deadline = time.monotonic() + timeout_s
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return self.drain()
            # Short waits: a signal handler only runs between Python bytecodes.
            self.wait(min(remaining, 0.1))
            got = self.drain()
            if got:
                return got

    def publisher_count(self) -> int:
        self._check_open()
        return int(self._pubsub.dynamic_config.number_of_publishers)


def pose_from_bytes(data: bytes) -> Pose:
    """A Pose from its raw 64 bytes (for tools that record samples)."""
    if len(data) != ctypes.sizeof(Pose):
        raise ValueError(f"a pose is {ctypes.sizeof(Pose)} bytes, got {len(data)}")
    return Pose.from_buffer_copy(data)
