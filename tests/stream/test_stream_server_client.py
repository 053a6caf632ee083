"""Threaded server and reconnecting client over loopback (port 0, no sleeps)."""

from __future__ import annotations

import queue
import signal
import socket
import struct
import threading

import numpy as np
import pytest

from cathsense.stream import igtl
from cathsense.stream.client import IGTLClient, backoff_delays
from cathsense.stream.server import IGTLServer

TIMEOUT = 10.0


def _frame(i: int, size: int = 0) -> bytes:
    msgs = [igtl.StringMessage("Frame", str(i), 1.0 + i)]
    if size:
        msgs.append(igtl.UnknownMessage("Pad", "PAD", b"\0" * size, 1.0))
    return b"".join(igtl.pack_message(m) for m in msgs)


def _strings(q: queue.Queue):
    """on_message callback keeping only STRING texts."""
    return lambda m: q.put(m.text) if isinstance(m, igtl.StringMessage) else None


def test_server_does_not_install_signal_handlers_and_binds_all_interfaces():
    before = (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM))
    server = IGTLServer(port=0)
    assert server.host == "0.0.0.0"
    with server:
        assert (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)) == before
        with socket.create_connection(("127.0.0.1", server.port), timeout=TIMEOUT):
            assert server.wait_for_clients(1, TIMEOUT)


def test_broadcast_without_clients_returns_immediately():
    with IGTLServer("127.0.0.1", 0) as server:
        assert [server.broadcast(_frame(i)) for i in range(100)] == [0] * 100
        assert server.counters().frames_dropped == 0


def test_several_clients_receive_every_frame_in_order():
    with IGTLServer("127.0.0.1", 0, queue_size=64) as server:  # 50 frames fit: no drops
        queues = [queue.Queue() for _ in range(3)]
        clients = [IGTLClient("127.0.0.1", server.port, _strings(q)).start() for q in queues]
        try:
            assert server.wait_for_clients(3, TIMEOUT)
            for i in range(50):
                server.broadcast(_frame(i))
            for q in queues:
                assert [q.get(timeout=TIMEOUT) for _ in range(50)] == [str(i) for i in range(50)]
        finally:
            for c in clients:
                c.stop()
        assert server.wait_for_clients(0, TIMEOUT)
        assert server.counters().clients_total == 3


def test_slow_client_drops_oldest_frames_without_blocking_others():
    """A client that never reads: its queue overflows (oldest dropped, counted) while a
    reading client, served in lockstep, gets every frame."""
    with IGTLServer("127.0.0.1", 0, queue_size=4) as server:
        fast = queue.Queue()
        slow = socket.create_connection(("127.0.0.1", server.port))
        slow.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        with IGTLClient("127.0.0.1", server.port, _strings(fast)):
            assert server.wait_for_clients(2, TIMEOUT)
            n = 200
            for i in range(n):
                server.broadcast(_frame(i, size=200_000))
                assert fast.get(timeout=TIMEOUT) == str(i)
            counters = server.counters()
        slow.close()
    assert counters.frames_dropped > 0
    assert counters.frames_sent + counters.frames_dropped <= 2 * n


def test_clients_connecting_and_leaving_repeatedly():
    with IGTLServer("127.0.0.1", 0) as server:
        steady = queue.Queue()
        with IGTLClient("127.0.0.1", server.port, _strings(steady)):
            assert server.wait_for_clients(1, TIMEOUT)
            for i in range(30):
                with socket.create_connection(("127.0.0.1", server.port), timeout=TIMEOUT) as s:
                    assert server.wait_for_clients(2, TIMEOUT)
                    server.broadcast(_frame(i))
                    assert s.recv(1)  # got (the start of) frame i
                assert server.wait_for_clients(1, TIMEOUT)
                assert steady.get(timeout=TIMEOUT) == str(i)
        assert server.counters().clients_total == 31


def test_server_counts_malformed_and_unknown_and_drops_corrupt_client(caplog):
    caplog.set_level("WARNING", logger="cathsense.stream.server")
    received = queue.Queue()
    with IGTLServer("127.0.0.1", 0, on_message=received.put) as server:
        steady = queue.Queue()
        with IGTLClient("127.0.0.1", server.port, _strings(steady)):
            with socket.create_connection(("127.0.0.1", server.port), timeout=TIMEOUT) as s:
                assert server.wait_for_clients(2, TIMEOUT)
                bad = bytearray(igtl.pack_message(igtl.StringMessage("X", "bad", 1.0)))
                bad[-1] ^= 1
                s.sendall(bytes(bad) + igtl.pack_header("NEWTYPE", "X", 1.0, b"ab") + b"ab"
                          + igtl.pack_message(igtl.StringMessage("X", "good", 1.0)))
                assert received.get(timeout=TIMEOUT).type_name == "NEWTYPE"
                assert received.get(timeout=TIMEOUT).text == "good"
                s.sendall(b"\xff" * igtl.HEADER_SIZE)  # corrupt header: server hangs up
                assert server.wait_for_clients(1, TIMEOUT)
            c = server.counters()
            assert (c.messages_received, c.messages_malformed, c.messages_unknown) == (2, 1, 1)
            server.broadcast(_frame(7))
            assert steady.get(timeout=TIMEOUT) == "7"
    logged = caplog.text
    assert "malformed message" in logged and "CRC mismatch" in logged
    assert "corrupt header" in logged


def test_client_reconnects_when_server_goes_away_and_comes_back():
    events = queue.Queue()
    got = queue.Queue()
    server = IGTLServer("127.0.0.1", 0).start()
    port = server.port
    client = IGTLClient("127.0.0.1", port, _strings(got), on_connection=events.put,
                        backoff_initial_s=0.01, backoff_max_s=0.05).start()
    try:
        assert events.get(timeout=TIMEOUT) is True
        assert server.wait_for_clients(1, TIMEOUT)
        server.broadcast(_frame(1))
        assert got.get(timeout=TIMEOUT) == "1"
        server.stop()
        assert events.get(timeout=TIMEOUT) is False
        assert not client.connected
        server = IGTLServer("127.0.0.1", port).start()
        assert events.get(timeout=TIMEOUT) is True
        assert server.wait_for_clients(1, TIMEOUT)
        server.broadcast(_frame(2))
        assert got.get(timeout=TIMEOUT) == "2"
        assert client.connects == 2 and client.disconnects == 1
    finally:
        client.stop()
        server.stop()


def test_client_counts_bad_messages_and_survives_corrupt_header():
    events = queue.Queue()
    got = queue.Queue()
    with IGTLServer("127.0.0.1", 0) as server:
        client = IGTLClient("127.0.0.1", server.port, got.put, on_connection=events.put,
                            backoff_initial_s=0.01, backoff_max_s=0.02)
        with client:
            assert events.get(timeout=TIMEOUT) is True
            assert server.wait_for_clients(1, TIMEOUT)
            bad = bytearray(igtl.pack_message(igtl.StringMessage("X", "bad", 1.0)))
            bad[-1] ^= 1
            server.broadcast(bytes(bad) + igtl.pack_header("NEWTYPE", "X", 1.0, b"") + _frame(3))
            assert got.get(timeout=TIMEOUT).type_name == "NEWTYPE"
            assert got.get(timeout=TIMEOUT).text == "3"
            assert (client.received, client.malformed, client.unknown) == (2, 1, 1)
            server.broadcast(struct.pack(">H", 9) + b"\0" * 56)  # corrupt header
            assert events.get(timeout=TIMEOUT) is False
            assert events.get(timeout=TIMEOUT) is True  # reconnected
            assert server.wait_for_clients(1, TIMEOUT)
            server.broadcast(_frame(4))
            assert got.get(timeout=TIMEOUT).text == "4"


def test_client_send_and_pose_decoding_through_server():
    got = queue.Queue()
    with IGTLServer("127.0.0.1", 0, on_message=got.put) as server:
        with IGTLClient("127.0.0.1", server.port, lambda m: None) as client:
            assert client.wait_connected(TIMEOUT)
            m = np.eye(4)
            m[:3, 3] = [1.0, 2.0, 3.0]
            assert client.send(igtl.TransformMessage("Sensor0ToTracker", m, 5.0))
            out = got.get(timeout=TIMEOUT)
            np.testing.assert_array_equal(out.matrix, m)
    assert not client.send(igtl.TransformMessage("Sensor0ToTracker", m, 5.0))


def test_backoff_delays_double_up_to_the_cap():
    assert backoff_delays(0.05, 0.3, 5) == [0.05, 0.1, 0.2, 0.3, 0.3]


@pytest.mark.parametrize(("initial", "cap"), [(0.0, 1.0), (1.0, 0.5)])
def test_client_rejects_bad_backoff(initial, cap):
    with pytest.raises(ValueError, match="backoff_initial_s <= backoff_max_s"):
        IGTLClient("127.0.0.1", 1, print, backoff_initial_s=initial, backoff_max_s=cap)


def test_server_rejects_bad_queue_size():
    with pytest.raises(ValueError, match="queue_size >= 1"):
        IGTLServer("127.0.0.1", 0, queue_size=0)


def test_stop_is_prompt_with_connected_clients():
    with IGTLServer("127.0.0.1", 0) as server:
        socks = [socket.create_connection(("127.0.0.1", server.port)) for _ in range(3)]
        assert server.wait_for_clients(3, TIMEOUT)
    done = threading.Event()
    threading.Thread(target=lambda: (server.stop(), done.set()), daemon=True).start()
    assert done.wait(TIMEOUT)
    for s in socks:
        assert s.recv(1) == b""
        s.close()


def test_failing_callbacks_do_not_stop_client_or_server():
    """An exception in a consumer's on_message is logged; the connection goes on."""
    got = queue.Queue()

    def flaky(q):
        def on_message(m):
            if m.text == "boom":
                raise RuntimeError("consumer bug")
            q.put(m.text)
        return on_message

    server_got = queue.Queue()
    with IGTLServer("127.0.0.1", 0, on_message=flaky(server_got)) as server:
        with IGTLClient("127.0.0.1", server.port, flaky(got)) as client:
            assert server.wait_for_clients(1, TIMEOUT)
            server.broadcast(igtl.pack_message(igtl.StringMessage("F", "boom")) + _frame(1))
            assert got.get(timeout=TIMEOUT) == "1"
            assert client.send(igtl.StringMessage("F", "boom"))
            assert client.send(igtl.StringMessage("F", "after"))
            assert server_got.get(timeout=TIMEOUT) == "after"
            assert client.connects == 1 and server.n_clients == 1
