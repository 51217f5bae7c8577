"""OpenIGTLink over TCP, as a server or a client, in one background thread; no ROS.

The messages are pyigtl's (``pack``, ``unpack``); the transport is ours, because
pyigtl 0.3.4's own server and client do not fit a node: its server takes no bind address
(``local_server`` or a network interface name), installs SIGINT/SIGTERM handlers, keeps
only the newest message per device, and drops the connection on a malformed message;
neither checks the body's CRC. Here:

* a message whose header or body is malformed (bad CRC, a type pyigtl cannot unpack, a
  body it fails on) is reported through ``on_dropped`` and dropped; the connection stays,
  since the header's body size keeps the stream in step. A header announcing more than
  ``max_body_bytes`` cannot be trusted: that connection is closed (reported);
* every received message is handed to ``on_message`` in order, none coalesced;
* ``send`` packs once and queues the bytes to every connected peer without blocking; a
  peer whose backlog exceeds ``max_backlog_bytes`` is disconnected (reported);
* ``remember=True`` keeps a device's newest message and sends it to each peer that
  connects later (the state, as Slicer expects on connecting);
* a client reconnects every ``reconnect_period`` s.

``on_message``, ``on_dropped``, ``on_problem`` and ``on_event`` are called from the
transport thread.
"""

from __future__ import annotations

import contextlib
import enum
import selectors
import socket
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from pyigtl.messages import CRC64, MessageBase

HEADER = struct.Struct("> H 12s 20s I I Q Q")  # version, type, device, seconds, fraction, body size, CRC
_RECV_BYTES = 1 << 16


class Mode(enum.Enum):
    SERVER = "server"
    CLIENT = "client"


@dataclass
class _Peer:
    sock: socket.socket
    name: str
    inbox: bytearray = field(default_factory=bytearray)
    outbox: bytearray = field(default_factory=bytearray)


class IgtlEndpoint:
    """An OpenIGTLink server (accepting any number of peers) or client (one server)."""

    def __init__(
        self,
        mode: Mode,
        host: str,
        port: int,
        on_message: Callable[[MessageBase], None],
        on_dropped: Callable[[str, str, str, str], None],
        on_problem: Callable[[str, str], None],
        on_event: Callable[[str], None] = lambda _text: None,
        max_body_bytes: int = 64 << 20,
        max_backlog_bytes: int = 64 << 20,
        reconnect_period: float = 1.0,
    ) -> None:
        """``on_dropped(reason, message_type, device_name, text)``: a received message
        dropped (``reason`` groups them for throttling: 'malformed' or 'unread type');
        ``on_problem(kind, text)``: a lost peer or a failed connection; ``on_event(text)``:
        a peer connected."""
        self.mode = mode
        self._address = (host, port)
        self._on_message, self._on_dropped = on_message, on_dropped
        self._on_problem, self._on_event = on_problem, on_event
        self._max_body, self._max_backlog = max_body_bytes, max_backlog_bytes
        self._reconnect_period = reconnect_period
        self._selector = selectors.DefaultSelector()
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self._wake_w.setblocking(False)
        self._selector.register(self._wake_r, selectors.EVENT_READ, None)
        self._lock = threading.Lock()  # guards _peers' outboxes and _remembered
        self._peers: dict[socket.socket, _Peer] = {}
        self._remembered: dict[str, bytes] = {}
        self._listener: socket.socket | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"igtl-{mode.value}", daemon=True)
        if mode is Mode.SERVER:
            listener = socket.create_server(self._address, reuse_port=False)
            listener.setblocking(False)
            self._listener = listener
            self._selector.register(listener, selectors.EVENT_READ, None)

    @property
    def port(self) -> int:
        """The bound port (a server) or the port connected to (a client)."""
        return self._listener.getsockname()[1] if self._listener is not None else self._address[1]

    @property
    def peer_count(self) -> int:
        with self._lock:
            return len(self._peers)

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        """Close every connection and the listener; joins the thread."""
        self._stop.set()
        self._wake()
        if self._thread.is_alive():
            self._thread.join(timeout=5.0)
        for sock in [*self._peers, self._listener, self._wake_r, self._wake_w]:
            if sock is not None:
                sock.close()
        self._selector.close()

    def send(self, message: MessageBase, remember: bool = False) -> int:
        """Queue ``message`` to every connected peer; the number of peers it went to."""
        data = message.pack()
        with self._lock:
            if remember:
                self._remembered[message.device_name] = data
            for peer in self._peers.values():
                peer.outbox += data
            count = len(self._peers)
        if count:
            self._wake()
        return count

    # -- the transport thread

    def _wake(self) -> None:
        with contextlib.suppress(OSError):  # already awake (a full pipe), or stopping
            self._wake_w.send(b"\0")

    def _run(self) -> None:
        next_connect = 0.0
        while not self._stop.is_set():
            if self.mode is Mode.CLIENT and not self._peers:
                now = time.monotonic()
                if now >= next_connect:
                    self._connect()
                    next_connect = now + self._reconnect_period
            self._update_interest()
            timeout = self._reconnect_period if self.mode is Mode.CLIENT and not self._peers else None
            for key, events in self._selector.select(timeout=timeout):
                sock = key.fileobj
                if sock is self._wake_r:
                    self._drain_wake()
                elif sock is self._listener:
                    self._accept()
                else:
                    peer = self._peers.get(sock)  # type: ignore[arg-type]
                    if peer is not None and events & selectors.EVENT_READ:
                        self._read(peer)
                    peer = self._peers.get(sock)  # type: ignore[arg-type]
                    if peer is not None and events & selectors.EVENT_WRITE:
                        self._write(peer)

    def _drain_wake(self) -> None:
        with contextlib.suppress(OSError):  # BlockingIOError: nothing left
            while self._wake_r.recv(4096):
                pass

    def _update_interest(self) -> None:
        with self._lock:
            for sock, peer in self._peers.items():
                events = selectors.EVENT_READ | (selectors.EVENT_WRITE if peer.outbox else 0)
                self._selector.modify(sock, events, None)

    def _add_peer(self, sock: socket.socket, name: str) -> None:
        sock.setblocking(False)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        with self._lock:
            peer = _Peer(sock, name)
            for data in self._remembered.values():
                peer.outbox += data
            self._peers[sock] = peer
        self._selector.register(sock, selectors.EVENT_READ, None)
        self._on_event(f"OpenIGTLink peer {name} connected")

    def _drop_peer(self, peer: _Peer, why: str) -> None:
        with self._lock:
            self._peers.pop(peer.sock, None)
        self._selector.unregister(peer.sock)
        peer.sock.close()
        self._on_problem("peer", f"OpenIGTLink peer {peer.name} {why}")

    def _accept(self) -> None:
        assert self._listener is not None
        try:
            sock, address = self._listener.accept()
        except (BlockingIOError, OSError):
            return
        self._add_peer(sock, f"{address[0]}:{address[1]}")

    def _connect(self) -> None:
        try:
            sock = socket.create_connection(self._address, timeout=self._reconnect_period)
        except OSError as exc:
            self._on_problem("connect", f"cannot connect to the OpenIGTLink server {self._address}: {exc}")
            return
        self._add_peer(sock, f"server {self._address[0]}:{self._address[1]}")

    def _read(self, peer: _Peer) -> None:
        try:
            data = peer.sock.recv(_RECV_BYTES)
        except BlockingIOError:
            return
        except OSError as exc:
            self._drop_peer(peer, f"lost: {exc}")
            return
        if not data:
            self._drop_peer(peer, "disconnected")
            return
        peer.inbox += data
        while len(peer.inbox) >= HEADER.size:
            _version, _kind, _device, _sec, _frac, body_size, crc = HEADER.unpack_from(peer.inbox)
            if body_size > self._max_body:
                self._drop_peer(peer, f"announced a {body_size}-byte body (over {self._max_body}): stream not trusted")
                return
            end = HEADER.size + body_size
            if len(peer.inbox) < end:
                return
            header, body = bytes(peer.inbox[: HEADER.size]), bytes(peer.inbox[HEADER.size : end])
            del peer.inbox[:end]
            self._deliver(peer, header, body, crc)

    def _deliver(self, peer: _Peer, header: bytes, body: bytes, crc: int) -> None:
        try:
            fields = MessageBase.parse_header(header)
        except (UnicodeDecodeError, struct.error) as exc:
            self._on_dropped("malformed", "?", "?", f"a message from {peer.name} with a malformed header: {exc}")
            return
        kind, device = fields["message_type"], fields["device_name"]
        what = f"{kind} {device!r} from {peer.name}"
        if CRC64(body) != crc:
            self._on_dropped("malformed", kind, device, f"{what}: CRC mismatch")
            return
        message = MessageBase.create_message(kind)
        if message is None:
            self._on_dropped("unread type", kind, device, f"{what}: a type this bridge does not read")
            return
        try:
            message.unpack(fields, body)
        except Exception as exc:  # pyigtl raises anything on a bad body: dropped
            self._on_dropped("malformed", kind, device, f"{what}: cannot unpack it ({type(exc).__name__}: {exc})")
            return
        self._on_message(message)

    def _write(self, peer: _Peer) -> None:
        with self._lock:
            backlog = len(peer.outbox)
            if backlog > self._max_backlog:
                peer.outbox.clear()
                problem = f"fell {backlog} bytes behind: disconnected"
            else:
                try:
                    del peer.outbox[: peer.sock.send(peer.outbox)]
                    return
                except BlockingIOError:
                    return
                except OSError as exc:
                    problem = f"lost: {exc}"
        self._drop_peer(peer, problem)
