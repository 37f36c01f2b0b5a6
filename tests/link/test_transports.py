"""One endpoint API over ptys between processes, pyserial URLs and error cases."""

import json
import os
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import serial

from link.endpoint import Endpoint
from link.errors import LinkError
from link.ids import STM32_COMPONENT, SYSTEM_ID
from link.transport import PtyPair, SerialTransport

ROOT = Path(__file__).resolve().parents[2]
N_FRAMES = 10_000
BATCH = 20


@pytest.mark.slow
@pytest.mark.process
def test_two_processes_exchange_10000_frames_each_way_over_a_pty_pair():
    pty = PtyPair()
    peer = subprocess.Popen([sys.executable, str(ROOT / "tests" / "scripts" / "pty_peer.py"),
                             pty.slave_path, str(N_FRAMES)],
                            stdout=subprocess.PIPE, cwd=ROOT, text=True)
    assert peer.stdout.readline().strip() == "ready"
    stm32 = Endpoint(pty.master, system_id=SYSTEM_ID, component_id=STM32_COMPONENT)
    received = []
    sent = 0
    deadline = time.monotonic() + 60
    try:
        while (sent < N_FRAMES or len(received) < N_FRAMES) and time.monotonic() < deadline:
            for _ in range(min(BATCH, N_FRAMES - sent)):
                stm32.send(stm32.mav.statefly_state_encode(
                    sent, 0.0, 0.1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
                sent += 1
            received += [f["capture_time_usec"] for f in stm32.poll(0.01)]
        report = json.loads(peer.stdout.readline())
        peer.wait(timeout=30)
    finally:
        peer.kill()
        pty.close()
    assert received == list(range(N_FRAMES))
    assert report["received"] == list(range(N_FRAMES))
    assert stm32.stats.seq_gaps == 0 and report["stats"]["seq_gaps"] == 0
    assert stm32.stats.crc_errors == 0 and report["stats"]["crc_errors"] == 0


def test_loop_url_round_trip():
    transport = SerialTransport("loop://")
    endpoint = Endpoint(transport, system_id=1, component_id=1)
    for _ in range(50):
        endpoint.send_heartbeat()
    frames = []
    for _ in range(10):
        frames += endpoint.poll(0.01)
    assert len(frames) == 50 and endpoint.is_up()
    endpoint.close()


@pytest.mark.slow
def test_loop_url_write_without_reader_fails_cleanly_instead_of_blocking():
    transport = SerialTransport("loop://")
    with pytest.raises(LinkError, match="timed out"):
        transport.write(bytes(5000))  # pyserial's loop:// queue holds 4096 bytes
    transport.close()


def test_socket_url_through_a_local_echo_server():
    server = socket.create_server(("127.0.0.1", 0))
    port = server.getsockname()[1]

    def echo_once():
        conn, _ = server.accept()
        with conn:
            conn.settimeout(5)
            try:
                while data := conn.recv(4096):
                    conn.sendall(data)
            except OSError:
                pass

    thread = threading.Thread(target=echo_once, daemon=True)
    thread.start()
    endpoint = Endpoint(SerialTransport(f"socket://127.0.0.1:{port}"), system_id=1, component_id=1)
    for _ in range(100):
        endpoint.send_heartbeat()
    frames = []
    deadline = time.monotonic() + 5
    while len(frames) < 100 and time.monotonic() < deadline:
        frames += endpoint.poll(0.05)
    endpoint.close()
    server.close()
    assert len(frames) == 100


def test_unknown_scheme_missing_device_and_busy_port_are_clear_errors():
    with pytest.raises(LinkError, match="unknown URL scheme 'bogus://'"):
        SerialTransport("bogus://x")
    with pytest.raises(LinkError, match="cannot open /dev/ttyStateFlyMissing"):
        SerialTransport("/dev/ttyStateFlyMissing")
    pty = PtyPair()
    holder = serial.Serial(pty.slave_path, exclusive=True)
    try:
        with pytest.raises(LinkError, match="lock"):
            SerialTransport(pty.slave_path)
    finally:
        holder.close()
        pty.close()


def test_pty_slave_opened_by_path_is_raw():
    pty = PtyPair()
    other = SerialTransport(pty.slave_path)
    data = bytes(range(256)) * 4  # every byte value, CR, LF, ^C and ^D included
    pty.master.write(data)
    got = b""
    deadline = time.monotonic() + 5
    while len(got) < len(data) and time.monotonic() < deadline:
        got += other.read(0.05)
    other.close()
    pty.close()
    assert got == data
    assert os.path.exists("/dev/ptmx")
