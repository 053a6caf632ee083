"""Threaded OpenIGTLink server: many clients at once, never blocks the publisher.

Each connected client gets a bounded send queue and its own sender and receiver threads.
:meth:`IGTLServer.broadcast` packs nothing and waits for nothing: it appends the already
packed bytes of one frame to every client's queue; when a queue is full (slow client) the
oldest frame is dropped and counted. No signal handlers are installed (the caller owns the
process). A client whose socket stalls for ``send_timeout_s`` is disconnected.
"""

from __future__ import annotations

import collections
import logging
import socket
import threading
import time
from dataclasses import dataclass

from cathsense.stream.igtl import MalformedMessage, MessageReader, UnknownMessage

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ServerCounters:
    """Snapshot of :class:`IGTLServer` counters."""

    clients: int
    clients_total: int
    frames_sent: int
    frames_dropped: int
    messages_received: int
    messages_malformed: int
    messages_unknown: int


class _Client:
    def __init__(self, server: IGTLServer, sock: socket.socket, address):
        self.server = server
        self.sock = sock
        self.address = address
        self.queue: collections.deque[bytes] = collections.deque()
        self.cond = threading.Condition()
        self.closed = False
        self.sent = 0
        self.dropped = 0
        self.reader = MessageReader(on_error=self._on_error)
        self.sender = threading.Thread(target=self._send_loop, daemon=True,
                                       name=f"igtl-send-{address}")
        self.receiver = threading.Thread(target=self._recv_loop, daemon=True,
                                         name=f"igtl-recv-{address}")

    def _on_error(self, exc: MalformedMessage) -> None:
        log.warning("client %s sent a malformed message: %s", self.address, exc)

    def enqueue(self, data: bytes) -> int:
        with self.cond:
            if self.closed:
                return 0
            dropped = 0
            while len(self.queue) >= self.server.queue_size:
                self.queue.popleft()
                dropped += 1
            self.queue.append(data)
            self.dropped += dropped
            self.cond.notify()
            return dropped

    def _send_loop(self) -> None:
        try:
            while True:
                with self.cond:
                    while not self.queue and not self.closed:
                        self.cond.wait()
                    if self.closed:
                        return
                    data = self.queue.popleft()
                self.sock.sendall(data)
                self.sent += 1
                self.server._count_sent()
        except OSError as exc:
            log.info("client %s: send failed (%s); disconnecting", self.address, exc)
        finally:
            self.close()

    def _recv_loop(self) -> None:
        try:
            while not self.closed:
                try:
                    data = self.sock.recv(65536)
                except TimeoutError:
                    continue
                if not data:
                    break
                for msg in self.reader.feed(data):
                    if isinstance(msg, UnknownMessage):
                        log.debug("client %s: ignored %s message", self.address, msg.type_name)
                    if self.server.on_message is not None:
                        try:
                            self.server.on_message(msg)
                        except Exception:  # a consumer bug must not drop the client
                            log.exception("on_message failed for %s", msg.type_name)
        except MalformedMessage as exc:
            log.warning("client %s: corrupt header (%s); disconnecting", self.address, exc)
        except OSError:
            pass
        finally:
            self.close()

    def close(self) -> None:
        with self.cond:
            if self.closed:
                return
            self.closed = True
            self.cond.notify_all()
        try:
            self.sock.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass
        self.sock.close()
        self.server._remove(self)


class IGTLServer:
    """An OpenIGTLink server publishing to any number of clients (3D Slicer, robots ...).

    Parameters
    ----------
    host : str
        Interface to bind; ``"0.0.0.0"`` (all interfaces) so that Slicer on another
        machine can connect. Tests use ``"127.0.0.1"``.
    port : int
        TCP port, 18944 is the OpenIGTLink default; 0 picks a free port (see :attr:`port`).
    queue_size : int
        Frames kept per client before the oldest is dropped.
    send_timeout_s : float
        A client that accepts no data for this long is disconnected.
    on_message : callable, optional
        Called (from a receiver thread) with each message a client sends.

    Use as a context manager or call :meth:`start` / :meth:`stop`.
    """

    def __init__(self, host: str = "0.0.0.0", port: int = 18944, *, queue_size: int = 32,
                 send_timeout_s: float = 5.0, on_message=None):
        if queue_size < 1:
            raise ValueError(f"expected queue_size >= 1, got {queue_size}")
        self.host = host
        self.requested_port = int(port)
        self.queue_size = int(queue_size)
        self.send_timeout_s = float(send_timeout_s)
        self.on_message = on_message
        self._sock: socket.socket | None = None
        self._thread: threading.Thread | None = None
        self._clients: list[_Client] = []
        self._lock = threading.Condition()
        self._stopping = False
        self._clients_total = 0
        self._sent = 0
        self._dropped = 0
        self._gone_counts = [0, 0, 0]  # received, malformed, unknown of clients that left
        self._departed: list[tuple] = []  # (address, frames sent, frames dropped)

    # ---------------------------------------------------------------- lifecycle
    def start(self) -> IGTLServer:
        sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.bind((self.host, self.requested_port))
        sock.listen(8)
        self._sock = sock
        self._thread = threading.Thread(target=self._accept_loop, daemon=True, name="igtl-accept")
        self._thread.start()
        log.info("OpenIGTLink server listening on %s:%d", self.host, self.port)
        return self

    @property
    def port(self) -> int:
        """The bound port (the actual one when 0 was requested)."""
        if self._sock is None:
            return self.requested_port
        return self._sock.getsockname()[1]

    def stop(self) -> None:
        with self._lock:
            self._stopping = True
            clients = list(self._clients)
        if self._sock is not None:
            try:
                self._sock.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
            self._sock.close()
        for c in clients:
            c.close()
        if self._thread is not None:
            self._thread.join(timeout=5)
        for c in clients:
            c.sender.join(timeout=5)
            c.receiver.join(timeout=5)

    def __enter__(self) -> IGTLServer:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def _accept_loop(self) -> None:
        while True:
            try:
                conn, addr = self._sock.accept()
            except OSError as exc:
                with self._lock:
                    if self._stopping:
                        return  # socket closed by stop()
                log.warning("accept failed (%s); retrying", exc)  # e.g. out of descriptors
                time.sleep(0.05)
                continue
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            conn.settimeout(self.send_timeout_s)
            client = _Client(self, conn, addr)
            with self._lock:
                if self._stopping:
                    conn.close()
                    return
                self._clients.append(client)
                self._clients_total += 1
                self._lock.notify_all()
            log.info("OpenIGTLink client connected from %s:%d", *addr[:2])
            client.sender.start()
            client.receiver.start()

    def _remove(self, client: _Client) -> None:
        with self._lock:
            if client in self._clients:
                self._clients.remove(client)
                r = client.reader
                self._departed.append((client.address, client.sent, client.dropped))
                self._gone_counts = [a + b for a, b in zip(
                    self._gone_counts, (r.received, r.malformed, r.unknown), strict=True)]
                log.info("OpenIGTLink client %s:%d left", *client.address[:2])
                self._lock.notify_all()

    def _count_sent(self) -> None:
        with self._lock:
            self._sent += 1

    # ---------------------------------------------------------------- publishing
    def broadcast(self, data: bytes) -> int:
        """Queue ``data`` (one frame's packed messages) for every client; returns the number
        of clients it was queued for. Never blocks on the network."""
        with self._lock:
            clients = list(self._clients)
        dropped = 0
        for c in clients:
            dropped += c.enqueue(data)
        if dropped:
            with self._lock:
                self._dropped += dropped
        return len(clients)

    @property
    def n_clients(self) -> int:
        with self._lock:
            return len(self._clients)

    def wait_for_clients(self, n: int, timeout: float | None = None) -> bool:
        """Block until exactly ``n`` clients are connected (True) or ``timeout`` (False)."""
        with self._lock:
            return self._lock.wait_for(lambda: len(self._clients) == n, timeout)

    def client_stats(self) -> dict:
        """``{(host, port): (frames sent, frames dropped)}`` of every client so far (the
        address is the client's; a later client reusing it replaces the entry)."""
        with self._lock:
            out = {a[:2]: (s, d) for a, s, d in self._departed}
            out.update({c.address[:2]: (c.sent, c.dropped) for c in self._clients})
            return out

    def counters(self) -> ServerCounters:
        with self._lock:
            clients = list(self._clients)
            return ServerCounters(
                clients=len(clients), clients_total=self._clients_total,
                frames_sent=self._sent, frames_dropped=self._dropped,
                messages_received=self._gone_counts[0] + sum(c.reader.received for c in clients),
                messages_malformed=self._gone_counts[1]
                + sum(c.reader.malformed for c in clients),
                messages_unknown=self._gone_counts[2] + sum(c.reader.unknown for c in clients),
            )
