"""The chunk link: ``EEChunk`` / ``Control`` down, ``RobotState`` up, over ZeroMQ.

The controller binds a ROUTER socket (:class:`ChunkLinkServer`); each policy box connects a
DEALER (:class:`ChunkLinkClient`). Every frame is one :mod:`wbc.messages` message (msgpack,
no pickle)::

    policy ── EEChunk / Control("hello" | "estop") ──▶ controller   (any time)
    VIO    ── PoseReading ───────────────────────────▶ controller   (sensor rate)
    policy ◀── RobotState ───────────────────────────── controller   (state_rate_hz)
    policy ◀── Control("sync") ──────────────────────── controller   (answer to a sync, once
                                                                      all before it is handled)

Security and robustness:

- Loopback by default. Binding anything but a loopback address (``tcp://127.0.0.1``,
  ``localhost``, ``::1``) or ``ipc://`` needs CurveZMQ keys (``python -m wbc.keys DIR``):
  the server's secret key and the folder of authorised client public keys; without them
  the server refuses to start. With keys a client whose public key is not authorised, or
  who does not know the server's public key, completes no handshake and gets nothing
  through; such handshakes are counted (``auth_failures``).
- Nothing a peer sends can raise out of :meth:`ChunkLinkServer.poll`: a frame over
  ``max_message_bytes`` (libzmq drops the connection at MAXMSGSIZE), a malformed message
  (anything :func:`wbc.messages.decode` refuses, or a RobotState sent down) or one over
  the rate limits (a token bucket on messages and one on bytes, checked *before* decoding)
  is dropped and counted in :class:`LinkStats`. At most ``max_per_poll`` messages are read
  per call, and none once ``poll_budget_s`` is spent, so one call costs about the budget
  plus one decode (<= 64 KiB) whatever arrives.
"""

from __future__ import annotations

import math
import time
import weakref
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import urlsplit

import zmq
import zmq.auth
from zmq.utils.monitor import recv_monitor_message

from wbc.keys import AUTHORIZED
from wbc.messages import (
    Control,
    EEChunk,
    MessageError,
    PoseReading,
    RobotState,
    decode,
    encode,
)

__all__ = [
    "ChunkLinkClient",
    "ChunkLinkConfig",
    "ChunkLinkError",
    "ChunkLinkServer",
    "LinkStats",
    "is_loopback",
]

_LOOPBACK_HOSTS = frozenset(("127.0.0.1", "localhost", "::1"))


class _ZmqResources:
    """One end's context, sockets and authenticator, released together.

    The owner (server or client) registers :meth:`release` with ``weakref.finalize``, so an
    end that is dropped without ``close()`` (a test that fails half way, an exception in the
    caller) still closes its sockets before its context terminates. Left to the garbage
    collector, a context and its sockets die in one cycle: the context's weak set of sockets
    is cleared first, and ``term()`` then waits forever on a socket it no longer sees.
    """

    def __init__(self) -> None:
        self.ctx: zmq.Context | None = zmq.Context()
        self.sockets: list[zmq.Socket] = []
        self.auth = None

    def socket(self, kind: int) -> zmq.Socket:
        s = self.ctx.socket(kind)
        s.setsockopt(zmq.LINGER, 0)
        self.sockets.append(s)
        return s

    def release(self) -> None:
        """Close every socket (the newest first), stop the authenticator, end the context."""
        while self.sockets:
            s = self.sockets.pop()
            try:
                s.disable_monitor()
            except zmq.ZMQError:
                pass
            s.close(0)
        if self.auth is not None:
            self.auth.stop()
            self.auth = None
        if self.ctx is not None:
            self.ctx.term()
            self.ctx = None


_AUTH_EVENTS = (
    zmq.EVENT_HANDSHAKE_FAILED_AUTH
    | zmq.EVENT_HANDSHAKE_FAILED_PROTOCOL
    | zmq.EVENT_HANDSHAKE_FAILED_NO_DETAIL
)


class ChunkLinkError(RuntimeError):
    """The link cannot start (bad endpoint, keys missing for a non-loopback bind)."""


def is_loopback(endpoint: str) -> bool:
    """True if ``endpoint`` can only be reached from this machine (loopback tcp, ipc, inproc).

    Raises:
        ChunkLinkError: if it is not a ``tcp://HOST:PORT``, ``ipc://`` or ``inproc://`` endpoint.
    """
    if endpoint.startswith(("ipc://", "inproc://")):
        return True
    if not endpoint.startswith("tcp://"):
        raise ChunkLinkError(f"endpoint {endpoint!r} is not tcp://HOST:PORT, ipc:// or inproc://")
    u = urlsplit(endpoint)
    try:
        port = u.port
    except ValueError:
        port = None
    if u.hostname is None or port is None:
        raise ChunkLinkError(f"endpoint {endpoint!r} is not tcp://HOST:PORT")
    return u.hostname in _LOOPBACK_HOSTS


@dataclass(frozen=True, kw_only=True)
class ChunkLinkConfig:
    """Settings of :class:`ChunkLinkServer`.

    Attributes:
        endpoint: where to bind (``tcp://HOST:PORT``; loopback unless keys are given).
        keys_dir: folder made by ``python -m wbc.keys``; None: no encryption (loopback only).
        max_message_bytes: largest frame accepted [B] (the largest valid EEChunk, 256
            points, is about 37 KiB).
        max_messages_per_s: sustained message rate accepted from all peers together [1/s].
        max_bytes_per_s: sustained byte rate accepted [B/s].
        burst_s: the buckets hold this many seconds of their rate [s].
        max_per_poll: most messages read from the socket in one :meth:`~ChunkLinkServer.poll`.
        poll_budget_s: :meth:`~ChunkLinkServer.poll` reads no further frame once it has
            spent this long [s] (the rest waits for the next call).
        max_peers: most clients RobotState is sent to.
        peer_timeout_s: a client not heard from for this long gets no more state [s].
        state_rate_hz: RobotState publishing rate [Hz].
    """

    endpoint: str = "tcp://127.0.0.1:5555"
    keys_dir: Path | None = None
    max_message_bytes: int = 64 * 1024
    max_messages_per_s: float = 200.0
    max_bytes_per_s: float = 4.0 * 1024 * 1024
    burst_s: float = 0.1
    max_per_poll: int = 32
    poll_budget_s: float = 0.0003
    max_peers: int = 4
    peer_timeout_s: float = 2.0
    state_rate_hz: float = 50.0

    def __post_init__(self) -> None:
        is_loopback(self.endpoint)  # raises on a malformed endpoint
        for name in (
            "max_messages_per_s",
            "max_bytes_per_s",
            "burst_s",
            "peer_timeout_s",
            "poll_budget_s",
        ):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise ChunkLinkError(f"ChunkLinkConfig.{name} must be finite and > 0, got {v!r}")
        if not 0 < self.state_rate_hz <= 1000:
            raise ChunkLinkError("ChunkLinkConfig.state_rate_hz must be in (0, 1000]")
        for name in ("max_message_bytes", "max_per_poll", "max_peers"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ChunkLinkError(f"ChunkLinkConfig.{name} must be an int >= 1, got {v!r}")
        if self.keys_dir is not None:
            object.__setattr__(self, "keys_dir", Path(self.keys_dir))


@dataclass
class LinkStats:
    """Counters of a :class:`ChunkLinkServer`.

    Attributes:
        received: frames read from the socket.
        chunks: EEChunks accepted by the link (the controller may still refuse them).
        controls: Control messages accepted.
        poses: PoseReading messages accepted.
        malformed: frames dropped as malformed (wrong framing or refused by the codec).
        rate_limited: frames dropped by the rate limits (not decoded).
        auth_failures: handshakes that failed (wrong or unknown CURVE key, plain text to a
            CURVE server).
        states_sent: RobotState frames sent.
        send_dropped: RobotState frames dropped because a peer's queue was full.
        last_error: text of the last drop.
    """

    received: int = 0
    chunks: int = 0
    controls: int = 0
    poses: int = 0
    malformed: int = 0
    rate_limited: int = 0
    auth_failures: int = 0
    states_sent: int = 0
    send_dropped: int = 0
    last_error: str = ""

    @property
    def refused(self) -> int:
        """Frames dropped for any reason."""
        return self.malformed + self.rate_limited


class _Bucket:
    """Token bucket: ``rate`` tokens/s, at most ``rate * burst_s`` stored."""

    def __init__(self, rate: float, burst_s: float, now: float) -> None:
        self.rate, self.cap = rate, max(1.0, rate * burst_s)
        self.tokens, self.t = self.cap, now

    def take(self, n: float, now: float) -> bool:
        self.tokens = min(self.cap, self.tokens + (now - self.t) * self.rate)
        self.t = now
        if self.tokens < n:
            return False
        self.tokens -= n
        return True


def _server_keys(d: Path) -> tuple[bytes, bytes, Path]:
    secret, auth = d / "server.key_secret", d / AUTHORIZED
    if not secret.is_file():
        raise ChunkLinkError(f"no {secret}; make the keys with `python -m wbc.keys {d}`")
    if not auth.is_dir() or not any(auth.glob("*.key")):
        raise ChunkLinkError(f"no authorised client keys in {auth}; see `python -m wbc.keys`")
    pub, sec = zmq.auth.load_certificate(str(secret))
    if sec is None:
        raise ChunkLinkError(f"{secret} holds no secret key")
    return pub, sec, auth


class ChunkLinkServer:
    """The controller's end of the chunk link (see the module docstring).

    Args:
        config: endpoint, keys and limits.

    Raises:
        ChunkLinkError: on a non-loopback endpoint without keys, missing key files, or an
            endpoint that cannot be bound.
    """

    def __init__(self, config: ChunkLinkConfig | None = None) -> None:
        self.config = cfg = ChunkLinkConfig() if config is None else config
        if cfg.keys_dir is None and not is_loopback(cfg.endpoint):
            raise ChunkLinkError(
                f"refusing to bind {cfg.endpoint} without encryption: binding anything but "
                "loopback needs CurveZMQ keys (--keys DIR; make them with `python -m wbc.keys DIR`)"
            )
        self.stats = LinkStats()
        self._zmq = z = _ZmqResources()
        self._release = weakref.finalize(self, z.release)
        try:
            self._sock = s = z.socket(zmq.ROUTER)
            s.setsockopt(zmq.MAXMSGSIZE, cfg.max_message_bytes)
            s.setsockopt(zmq.RCVHWM, 256)
            s.setsockopt(zmq.SNDHWM, 64)
            if cfg.keys_dir is not None:
                from zmq.auth.thread import ThreadAuthenticator

                pub, sec, auth_dir = _server_keys(cfg.keys_dir)
                z.auth = ThreadAuthenticator(z.ctx)
                z.auth.start()
                z.auth.configure_curve(domain="*", location=str(auth_dir))
                s.curve_secretkey, s.curve_publickey, s.curve_server = sec, pub, True
            self._mon = s.get_monitor_socket(_AUTH_EVENTS)
            z.sockets.append(self._mon)
            s.bind(cfg.endpoint)
        except zmq.ZMQError as e:
            self.close()
            raise ChunkLinkError(f"cannot bind {cfg.endpoint}: {e}") from None
        except ChunkLinkError:
            self.close()
            raise
        now = time.monotonic()
        self._msgs = _Bucket(cfg.max_messages_per_s, cfg.burst_s, now)
        self._bytes = _Bucket(cfg.max_bytes_per_s, cfg.burst_s, now)
        self._peers: dict[bytes, float] = {}  # identity -> last heard [monotonic s]
        self._syncs: list[tuple[bytes, Control]] = []  # to answer in flush_syncs
        self._last_state = -math.inf

    @property
    def endpoint(self) -> str:
        """The bound endpoint (with the real port if the config asked for ``:0``... as bound)."""
        return self._sock.getsockopt_string(zmq.LAST_ENDPOINT)

    @property
    def peers(self) -> int:
        """Clients heard from within ``peer_timeout_s``."""
        return len(self._peers)

    def _drop(self, field: str, why: str) -> None:
        setattr(self.stats, field, getattr(self.stats, field) + 1)
        self.stats.last_error = why

    def poll(self) -> list[EEChunk | Control | PoseReading]:
        """Read what has arrived (at most ``max_per_poll`` frames); never blocks or raises.

        Returns:
            The accepted messages in arrival order (EEChunk, Control and PoseReading).
        """
        out: list[EEChunk | Control | PoseReading] = []
        st, cfg = self.stats, self.config
        self._drain_monitor()
        t_end = time.perf_counter() + cfg.poll_budget_s
        for _ in range(cfg.max_per_poll):
            if time.perf_counter() > t_end:
                break
            try:
                frames = self._sock.recv_multipart(zmq.NOBLOCK)
            except zmq.Again:
                break
            except zmq.ZMQError as e:  # pragma: no cover - a closed socket, nothing to read
                self._drop("malformed", f"recv failed: {e}")
                break
            st.received += 1
            now = time.monotonic()
            if len(frames) != 2:
                self._drop("malformed", f"{len(frames) - 1} payload frames, expected 1")
                continue
            ident, data = frames
            if not self._msgs.take(1.0, now) or not self._bytes.take(len(data), now):
                self._drop("rate_limited", "over the rate limit")
                continue
            try:
                msg = decode(data)
            except MessageError as e:
                self._drop("malformed", str(e)[:200])
                continue
            if isinstance(msg, RobotState):
                self._drop("malformed", "a client sent a RobotState")
                continue
            if ident in self._peers or len(self._peers) < cfg.max_peers:
                self._peers[ident] = now
            if isinstance(msg, EEChunk):
                st.chunks += 1
            elif isinstance(msg, PoseReading):
                st.poses += 1
            else:
                st.controls += 1
                if msg.command == "sync" and len(self._syncs) < cfg.max_per_poll:
                    self._syncs.append((ident, msg))
            out.append(msg)
        return out

    def flush_syncs(self, state: RobotState | None = None) -> int:
        """Answer the ``sync`` Controls of the last polls (call once their messages are
        handled: a client's sync then means "all I sent before it is in"); how many.

        Args:
            state: the controller's RobotState of its last tick, sent to each syncing client
                just before its answer (so a client that syncs holds that state when the
                answer comes, whatever the rate limit of :meth:`publish` let through).
        """
        n = 0
        data = encode(state) if state is not None and self._syncs else None
        for ident, msg in self._syncs:
            try:
                if data is not None:
                    self._sock.send_multipart((ident, data), zmq.NOBLOCK)
                    self.stats.states_sent += 1
                self._sock.send_multipart((ident, encode(msg)), zmq.NOBLOCK)
                n += 1
            except zmq.ZMQError:
                self.stats.send_dropped += 1
        self._syncs.clear()
        return n

    def _drain_monitor(self) -> None:
        while True:
            try:
                ev = recv_monitor_message(self._mon, zmq.NOBLOCK)
            except zmq.Again:
                return
            except zmq.ZMQError:  # pragma: no cover - monitor closed
                return
            if ev["event"] & _AUTH_EVENTS:
                self.stats.auth_failures += 1
                self.stats.last_error = "a handshake failed (unauthenticated client)"

    def publish(self, state: RobotState, force: bool = False) -> bool:
        """Send ``state`` to every live client, at most ``state_rate_hz`` unless ``force``.

        Returns:
            True if it was sent (to zero or more clients).
        """
        now = time.monotonic()
        if not force and now - self._last_state < 1.0 / self.config.state_rate_hz:
            return False
        self._last_state = now
        stale = [k for k, t in self._peers.items() if now - t > self.config.peer_timeout_s]
        for k in stale:
            del self._peers[k]
        if not self._peers:
            return True
        data = encode(state)
        for ident in self._peers:
            try:
                self._sock.send_multipart((ident, data), zmq.NOBLOCK)
                self.stats.states_sent += 1
            except zmq.ZMQError:  # Again (queue full) or the peer went away
                self.stats.send_dropped += 1
        return True

    def close(self) -> None:
        """Close the socket and stop the authenticator (idempotent)."""
        self._release()

    def __enter__(self) -> ChunkLinkServer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class ChunkLinkClient:
    """The policy side's end: send chunks and e-stops, read the controller's RobotState.

    Args:
        endpoint: the controller's endpoint (``tcp://HOST:PORT``).
        keys_dir: a folder holding ``client.key_secret`` (this client's pair) and
            ``server.key`` (the controller's public key); None: plain text (loopback).
        client_name: the pair to use in ``keys_dir`` (``<name>.key_secret``).
        hello_period_s: how often an idle client says hello so that state keeps coming [s].

    Raises:
        ChunkLinkError: if the key files are missing.
    """

    def __init__(
        self,
        endpoint: str,
        keys_dir: Path | str | None = None,
        client_name: str = "client",
        hello_period_s: float = 0.5,
    ) -> None:
        is_loopback(endpoint)
        self.endpoint = endpoint
        self._zmq = _ZmqResources()
        self._release = weakref.finalize(self, self._zmq.release)
        self._sock = s = self._zmq.socket(zmq.DEALER)
        s.setsockopt(zmq.MAXMSGSIZE, 1 << 20)
        s.setsockopt(zmq.SNDHWM, 64)
        if keys_dir is not None:
            d = Path(keys_dir)
            mine, theirs = d / f"{client_name}.key_secret", d / "server.key"
            for p in (mine, theirs):
                if not p.is_file():
                    self.close()
                    raise ChunkLinkError(f"no {p}; see `python -m wbc.keys`")
            pub, sec = zmq.auth.load_certificate(str(mine))
            server_pub, _ = zmq.auth.load_certificate(str(theirs))
            s.curve_secretkey, s.curve_publickey, s.curve_serverkey = sec, pub, server_pub
        s.connect(endpoint)
        self.latest: RobotState | None = None
        self.states = 0
        self.malformed = 0
        self._hello_period = hello_period_s
        self._last_sent = -math.inf
        self._sync_n = 0
        self._synced = ""
        self.hello()

    def send(self, msg: EEChunk | Control | PoseReading) -> bool:
        """Queue one message; False if the queue is full (nothing connected yet, or slow)."""
        try:
            self._sock.send(encode(msg), zmq.NOBLOCK)
        except zmq.Again:
            return False
        self._last_sent = time.monotonic()
        return True

    def send_chunk(self, chunk: EEChunk) -> bool:
        """Send a chunk (robot clock timestamps, odom poses)."""
        return self.send(chunk)

    def send_pose(self, reading: PoseReading) -> bool:
        """Send a pose sensor's reading of the trunk (see :mod:`wbc.serve` for its use)."""
        return self.send(reading)

    def hello(self) -> bool:
        """Register with the controller so that RobotState comes."""
        return self.send(Control(command="hello"))

    def reset(self) -> bool:
        """Ask the controller to forget its trajectory and re-zero odom where the base is."""
        return self.send(Control(command="reset"))

    def estop(self, reason: str = "") -> bool:
        """Ask the controller for joint damping (it stays there until restarted)."""
        return self.send(Control(command="estop", reason=reason[:200]))

    def sync(self, timeout_s: float = 1.0) -> bool:
        """Wait until the controller has handled everything sent before this call.

        Returns:
            True when the controller answered within ``timeout_s`` [s] (RobotStates that
            arrive meanwhile are kept in :attr:`latest`).
        """
        self._sync_n += 1
        token = str(self._sync_n)
        if not self.send(Control(command="sync", reason=token)):
            return False
        t_end = time.monotonic() + timeout_s
        while True:
            if self._synced == token:
                return True
            left = t_end - time.monotonic()
            if left <= 0:
                return False
            self.poll(min(left, self._hello_period))

    def poll(self, timeout_s: float = 0.0) -> RobotState | None:
        """Read everything that arrived, waiting up to ``timeout_s`` for the first frame.

        Returns:
            The newest RobotState received by this call, or None if none came.
        """
        if time.monotonic() - self._last_sent > self._hello_period:
            self.hello()
        newest = None
        timeout_ms = max(0, int(timeout_s * 1000))
        if not self._sock.poll(timeout_ms, zmq.POLLIN):
            return None
        while True:
            try:
                data = self._sock.recv(zmq.NOBLOCK)
            except zmq.Again:
                break
            try:
                msg = decode(data)
            except MessageError:
                self.malformed += 1
                continue
            if isinstance(msg, RobotState):
                newest = self.latest = msg
                self.states += 1
            elif isinstance(msg, Control) and msg.command == "sync":
                self._synced = msg.reason
        return newest

    def wait_state(self, timeout_s: float) -> RobotState | None:
        """The next RobotState to arrive within ``timeout_s`` [s], or None."""
        t_end = time.monotonic() + timeout_s
        while True:
            left = t_end - time.monotonic()
            if left <= 0:
                return None
            s = self.poll(min(left, self._hello_period))
            if s is not None:
                return s

    def close(self) -> None:
        """Close the socket (idempotent)."""
        self._release()

    def __enter__(self) -> ChunkLinkClient:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
