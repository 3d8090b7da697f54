"""Bad input never crashes the simulator or stops it serving."""

import socket
import time

import pytest

from mocaplab.acquisition.protocol.codec import AsciiReply, ReplyDecoder, encode_command
from mocaplab.simulators.device import Device, DeviceSettings
from mocaplab.simulators.library import build_scene
from mocaplab.simulators.server import TcpServer


@pytest.fixture
def server():
    scene = build_scene(None, None, None, None)[0]
    srv = TcpServer(Device(scene, settings=DeviceSettings(preloaded=True)), "127.0.0.1",
                    0).start()
    yield srv
    srv.stop()


def talk(sock, data, want=1, timeout=2.0):
    sock.sendall(data)
    d = ReplyDecoder()
    out, deadline = [], time.monotonic() + timeout
    sock.settimeout(0.1)
    while len(out) < want and time.monotonic() < deadline:
        try:
            chunk = sock.recv(65536)
        except TimeoutError:
            continue
        if not chunk:
            break
        out += d.feed(chunk)
    return out


def still_serving(srv):
    assert srv.wait_idle(5.0)
    with socket.create_connection(srv.address, timeout=2) as s:
        (reply,) = talk(s, encode_command("APIREV"))
        assert reply == AsciiReply(b"G.003.004")


def test_garbage_and_overlong_commands_get_errors(server):
    with socket.create_connection(server.address, timeout=2) as s:
        replies = talk(s, b"\x00\xff\xfe garbage\r" + b"A" * 5000 + b"\r" + b"INIT:0000\r",
                       want=3)
        texts = [r.text for r in replies]
        assert texts == ["ERROR01", "ERROR02", "ERROR04"]
        assert talk(s, encode_command("INIT")) == [AsciiReply(b"OKAY")]
    still_serving(server)


def test_command_split_across_many_writes(server):
    with socket.create_connection(server.address, timeout=2) as s:
        s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        for byte in encode_command("APIREV")[:-1]:
            s.sendall(bytes([byte]))
            time.sleep(0.001)
        assert talk(s, b"\r") == [AsciiReply(b"G.003.004")]
    still_serving(server)


def test_half_a_command_then_silence_then_leaving(server):
    with socket.create_connection(server.address, timeout=2) as s:
        s.sendall(b"APIR")
        time.sleep(0.2)
    still_serving(server)


def test_client_vanishing_mid_reply(server):
    s = socket.create_connection(server.address, timeout=2)
    s.sendall(encode_command("INIT") + encode_command("TSTART")
              + encode_command("STREAM", "--id=x BX 0809"))
    seen = b""
    while b"\xd4\xb5" not in seen:          # the server is pushing frames now
        chunk = s.recv(65536)
        assert chunk, "the server closed the connection"
        seen += chunk
    s.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, b"\x01\x00\x00\x00\x00\x00\x00\x00")
    s.close()                              # reset mid-stream
    still_serving(server)


def test_a_second_client_may_read_and_move_the_pointer(server):
    with socket.create_connection(server.address, timeout=2) as first:
        assert talk(first, encode_command("INIT")) == [AsciiReply(b"OKAY")]
        with socket.create_connection(server.address, timeout=2) as second:
            assert talk(second, encode_command("APIREV")) == [AsciiReply(b"G.003.004")]
            assert talk(second, encode_command("SET", "Sim.Pointer.Target=VRASIS")) == [
                AsciiReply(b"OKAY")]
            assert talk(second, encode_command("INIT")) == [AsciiReply(b"ERROR39")]
            assert talk(second, encode_command("SET", "Param.System Beeper=0")) == [
                AsciiReply(b"ERROR39")]
        (reply,) = talk(first, encode_command("GET", "Sim.Pointer.Target"))
        assert reply.text == "Sim.Pointer.Target=VRASIS"


@pytest.mark.parametrize("name,params", [
    ("PHINF", "01ZZZZ"),                 # once an uncaught ValueError: the session was dropped
    ("PHINF", "01 001"),
    ("PVWR", "01-040" + "00" * 64),      # a signed address once grew the ROM
    ("PVWR", "01 040" + "00" * 64),
    ("PVWR", "010040" + "0 " * 64),      # spaces that bytes.fromhex would have skipped
    ("PENA", "ZZD"),
])
def test_malformed_parameters_get_the_device_error(server, name, params):
    with socket.create_connection(server.address, timeout=2) as s:
        assert talk(s, encode_command("INIT")) == [AsciiReply(b"OKAY")]
        (reply,) = talk(s, encode_command(name, params))
        assert reply == AsciiReply(b"ERROR07")
        (reply,) = talk(s, encode_command("PHINF", "010001"))     # the session goes on
        assert reply.text.startswith("04")
    still_serving(server)


def test_malformed_parameters_over_the_pseudo_terminal():
    """The pseudo-terminal's server thread once died on a malformed parameter and never answered
    again while the process stayed up."""
    import os

    from mocaplab.simulators.server import PtyServer

    scene = build_scene(None, None, None, None)[0]
    srv = PtyServer(Device(scene, settings=DeviceSettings(preloaded=True))).start()
    fd = os.open(srv.path, os.O_RDWR | os.O_NOCTTY)
    try:
        d = ReplyDecoder()

        def ask(cmd, params=""):
            os.write(fd, encode_command(cmd, params))
            out, deadline = [], time.monotonic() + 5
            while not out and time.monotonic() < deadline:
                import select

                if select.select([fd], [], [], 0.1)[0]:
                    out = d.feed(os.read(fd, 65536))
            return out

        assert ask("INIT") == [AsciiReply(b"OKAY")]
        assert ask("PHINF", "01ZZZZ") == [AsciiReply(b"ERROR07")]
        assert ask("APIREV") == [AsciiReply(b"G.003.004")]
    finally:
        os.close(fd)
        srv.stop()


def test_an_idle_controller_loses_control_to_a_client_that_asks():
    """A client that holds control and sends nothing (a crashed script) once locked the device
    for ever. After ``idle_takeover_s`` without a command, and with nothing streaming, the next
    client to ask takes control; before that it is a monitor connection (ERROR39)."""
    now = [0.0]
    scene = build_scene(None, None, None, None)[0]
    srv = TcpServer(Device(scene, settings=DeviceSettings(preloaded=True)), "127.0.0.1", 0,
                    idle_takeover_s=60.0, clock=lambda: now[0]).start()
    try:
        with socket.create_connection(srv.address, timeout=2) as idle:
            assert talk(idle, encode_command("INIT")) == [AsciiReply(b"OKAY")]
            now[0] += 59.0
            with socket.create_connection(srv.address, timeout=2) as second:
                assert talk(second, encode_command("INIT")) == [AsciiReply(b"ERROR39")]
            now[0] += 2.0                                   # 61 s without a command
            with socket.create_connection(srv.address, timeout=2) as third:
                assert talk(third, encode_command("INIT")) == [AsciiReply(b"OKAY")]
                assert talk(third, encode_command("APIREV")) == [AsciiReply(b"G.003.004")]
                idle.settimeout(5)
                assert idle.recv(100) == b""                # the idle one was let go
    finally:
        srv.stop()
