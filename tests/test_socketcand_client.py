"""myod's socketcand client (``drivers/socketcand_client.py``) against ``myod sim``'s server on a real TCP
socket: frames both ways unchanged, a burst read whole, a frame split across reads put together, what is
not a frame never yielded, a closed server a lost link; and no warning on the way (python-can's client
logs one per read that ends inside a frame)."""

from __future__ import annotations

import logging
import time

import can
import pytest

from drivers.socketcand_client import SocketcandBus
from drivers.transport import CanTransport, link_failure
from sim_backend.socketcand import SocketcandServer


@pytest.fixture
def served(request):
    channel = f"socketcand-client-test-{request.node.name}"
    server = SocketcandServer(channel, port=0)
    server.start()
    boards = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    client = SocketcandBus("can0", host="127.0.0.1", port=server.address[1], tcp_tune=True)
    _synced(boards, client)
    yield server, boards, client
    client.shutdown()
    boards.shutdown()
    server.stop()


def _synced(boards: can.BusABC, client: SocketcandBus, within_s: float = 20.0) -> None:
    """Until a frame from the boards' side has come through (the server forwards a client's frames only
    once its side of the bus is up, after the handshake): a sentinel every 50 ms, then nothing waiting."""
    deadline = time.monotonic() + within_s
    while time.monotonic() < deadline:
        boards.send(can.Message(arbitration_id=0x7FF, is_extended_id=False, data=b""))
        if client.recv(timeout=0.05) is not None:
            break
    else:
        raise AssertionError("no frame came through the socketcand server")
    while client.recv(timeout=0.2) is not None:
        pass


def received(client: SocketcandBus, n: int, within_s: float = 20.0) -> list[can.Message]:
    got, deadline = [], time.monotonic() + within_s
    while len(got) < n and time.monotonic() < deadline:
        msg = client.recv(timeout=0.05)
        if msg is not None:
            got.append(msg)
    return got


def test_a_burst_of_frames_arrives_whole_in_order_and_without_a_warning(served, caplog):
    _, boards, client = served
    sent = [can.Message(arbitration_id=0x120 + (k % 22), is_extended_id=False, data=bytes([k % 256] * (k % 9)))
            for k in range(2000)]
    with caplog.at_level(logging.DEBUG):
        for msg in sent:
            boards.send(msg)
        got = received(client, len(sent))
    assert [(m.arbitration_id, bytes(m.data), m.dlc) for m in got] == \
        [(m.arbitration_id, bytes(m.data), m.dlc) for m in sent]
    assert all(m.timestamp > 0 and not m.is_extended_id for m in got)
    assert not [r for r in caplog.records if r.levelno >= logging.WARNING]


def test_frames_sent_by_the_client_reach_the_bus_unchanged(served):
    _, boards, client = served
    for msg in (can.Message(arbitration_id=0x110, is_extended_id=False, data=bytes(range(8))),
                can.Message(arbitration_id=0x1ABCDEF, is_extended_id=True, data=b"\x01\x02"),
                can.Message(arbitration_id=0x7F0, is_extended_id=False, data=b"")):
        client.send(msg)
        echo = boards.recv(timeout=2.0)
        assert (echo.arbitration_id, echo.is_extended_id, bytes(echo.data)) == \
            (msg.arbitration_id, msg.is_extended_id, bytes(msg.data))


def test_a_frame_split_across_reads_is_put_together_and_garbage_is_counted_not_yielded(served):
    _, _, client = served
    text = b"< frame 120 1.5 0102 >< ok >< frame 1"
    client._parse(text)
    client._parse(client._pending + b"21 2.25 0A0B0C >< frame 122 3.0 ABC >< frame 123 4.0 " + b"00" * 9 + b" >")
    got = [client._frames.popleft() for _ in range(len(client._frames))]
    assert [(m.arbitration_id, bytes(m.data), m.timestamp) for m in got] == \
        [(0x120, b"\x01\x02", 1.5), (0x121, b"\x0a\x0b\x0c", 2.25)]
    assert client.ignored == 2  # an odd payload and one of nine bytes
    client._parse(b"x" * 5000)  # no end in sight: dropped
    assert client._pending == b"" and client.ignored == 3


def test_a_server_that_goes_away_is_a_lost_link_for_the_transport(served):
    server, _, client = served
    transport = CanTransport(client, channel_name="can0")
    server.stop()
    client._sock.shutdown(2)  # (what the server's end closing looks like from here)
    deadline = time.monotonic() + 5.0
    while transport.lost is None and time.monotonic() < deadline:
        list(transport.receive())
    assert transport.lost is not None and "robot link lost" in transport.lost


def test_a_server_that_is_not_socketcand_is_refused_saying_what_came(tmp_path):
    import socket
    import threading

    listener = socket.create_server(("127.0.0.1", 0))

    def answer() -> None:
        conn, _ = listener.accept()
        conn.sendall(b"HTTP/1.1 400 Bad Request\r\n\r\n" * 200)
        time.sleep(0.5)
        conn.close()
    threading.Thread(target=answer, daemon=True).start()
    with pytest.raises(can.CanError, match="expected < hi >") as raised:
        SocketcandBus("can0", port=listener.getsockname()[1])
    assert not link_failure(raised.value)
    listener.close()


def test_the_boards_never_wait_for_a_client_that_stopped_reading_and_the_others_still_get_their_frames(served,
                                                                                                         caplog):
    """A client that does not read (a SIGSTOPped daemon, a hung tool) fills its socket (about 3 MB here); the boards' side sends
    straight to every client's socket and must go on ticking: that client's frames beyond its backlog are
    dropped whole (counted when it leaves), a client that reads gets every burst through to the last."""
    import socket
    import threading

    server, _, client = served
    boards = server.boards_bus()
    stuck = socket.socket()
    stuck.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    stuck.connect(("127.0.0.1", server.address[1]))
    for token, reply in ((b"< hi >", b"< open can0 >"), (b"< ok >", b"< rawmode >"), (b"< ok >", None)):
        assert stuck.recv(64) == token
        if reply:
            stuck.sendall(reply)
    got: list[can.Message] = []
    reading = threading.Thread(target=lambda: got.extend(received(client, 5000 * 22 + 1, within_s=60.0)), daemon=True)
    reading.start()
    burst = [can.Message(arbitration_id=0x120 + k, is_extended_id=False, data=bytes([k] * 8)) for k in range(22)]
    sending = threading.Thread(target=lambda: [boards.send_many(burst) or time.sleep(0.0005) for _ in range(5000)],
                               daemon=True)
    with caplog.at_level(logging.INFO, logger="sim_backend.socketcand"):
        sending.start()
        sending.join(timeout=60.0)
        assert not sending.is_alive(), "the boards' side blocked on a client that does not read"
        boards.send(can.Message(arbitration_id=0x7EE, is_extended_id=False, data=b"end"))
        reading.join(timeout=60.0)
        stuck.close()
        deadline = time.monotonic() + 10.0
        while not [r for r in caplog.records if "writes dropped" in r.getMessage()] and time.monotonic() < deadline:
            time.sleep(0.05)
    boards.shutdown()
    assert got and got[-1].arbitration_id == 0x7EE
    assert [m.arbitration_id for m in got[:22]] == [m.arbitration_id for m in burst]  # whole frames, in order
    assert [r for r in caplog.records if "writes dropped: it did not read" in r.getMessage()], [r.getMessage() for r in caplog.records]
