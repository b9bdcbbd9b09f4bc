"""`record --live`: a WebSocket client speaking the Foxglove protocol subscribes and receives the
decoded frames and the violations as the traffic passes, on the channels the MCAP file holds."""
import json
import signal
import struct
import subprocess
import sys
import time

import pytest
import serial

pytest.importorskip("foxglove")
ws_sync = pytest.importorskip("websockets.sync.client")

from tetra_conformance.captures.reader import read_capture  # noqa: E402
from tetra_conformance.conformance.reference_impl.serial_server import start_pty_board  # noqa: E402
from tetra_conformance.spec import serial_grammar  # noqa: E402


def _text_messages(ws, until, timeout=5.0):
    """Text messages until one with op `until` (the server's info and advertisements)."""
    end = time.monotonic() + timeout
    got = []
    while time.monotonic() < end:
        m = ws.recv(timeout=max(0.01, end - time.monotonic()))
        if isinstance(m, str):
            got.append(json.loads(m))
            if got[-1].get("op") == until:
                return got
    raise AssertionError(f"no {until} message: {got}")


def test_a_foxglove_client_receives_decoded_frames_and_violations(tmp_path):
    board = start_pty_board("drive", faults={"late-answer"})
    out = tmp_path / "live.mcap"
    proc = subprocess.Popen([sys.executable, "-m", "tetra_conformance", "record", "drive", "--target",
                             board.path, "--live", "127.0.0.1:0", "-o", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        live = proc.stderr.readline()
        assert live.startswith("live view: ws://127.0.0.1:"), live + proc.stderr.read()
        url = live.split()[2]
        host_port = proc.stdout.readline().split(": ", 1)[1].strip()
        with ws_sync.connect(url, subprotocols=["foxglove.sdk.v1", "foxglove.websocket.v1"], open_timeout=5) as ws:
            msgs = _text_messages(ws, "advertise")
            channels = {c["topic"]: c for m in msgs if m["op"] == "advertise" for c in m["channels"]}
            assert {"/tetra/drive/host_to_board", "/tetra/drive/board_to_host", "/tetra/drive/decoded",
                    "/tetra/drive/violations"} <= set(channels)
            assert channels["/tetra/drive/decoded"]["schemaName"] == "tetra.Frame"
            subs = {1: "/tetra/drive/decoded", 2: "/tetra/drive/violations"}
            ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                {"id": i, "channelId": channels[t]["id"]} for i, t in subs.items()]}))
            time.sleep(0.2)  # the subscription reaches the server before the traffic
            host = serial.Serial(host_port, 115200, timeout=1)
            host.write(serial_grammar().encode_request("AA"))
            assert host.read(12)  # the board's answer, forwarded (late, by the fault)
            host.close()
            got = {1: [], 2: []}
            end = time.monotonic() + 5
            while time.monotonic() < end and not (len(got[1]) >= 2 and got[2]):
                m = ws.recv(timeout=max(0.01, end - time.monotonic()))
                if isinstance(m, bytes) and m[0] == 1:
                    sub, _ = struct.unpack_from("<IQ", m, 1)
                    got[sub].append(json.loads(m[13:]))
        assert [(f["direction"], f["command"]) for f in got[1][:2]] == [
            ("host_to_board", "AA"), ("board_to_host", "AA")]
        assert got[1][1]["kind"] == "ascii" and "left_status" in got[1][1]["fields"]
        assert got[2][0]["rule"] == "late-answer" and got[2][0]["command"] == "AA"
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.wait(10)
        board.shutdown()
    assert any(getattr(i, "link", None) == "drive" for i in read_capture(out))  # written and closed
    from mcap.reader import make_reader
    with open(out, "rb") as fh:  # the file holds the same channels, schemas and violations
        reader = make_reader(fh)
        summary = reader.get_summary()
        in_file = {c.topic: summary.schemas.get(c.schema_id) for c in summary.channels.values()}
        violations = [json.loads(m.data) for _, c, m in reader.iter_messages(topics=["/tetra/drive/violations"])]
    assert in_file["/tetra/drive/decoded"].name == "tetra.Frame"
    assert in_file["/tetra/drive/violations"].name == "tetra.Violation"
    assert violations[0] == got[2][0]


def test_record_tcp_decodes_and_judges_each_connection(tmp_path):
    import socket
    from mcap.reader import make_reader
    from tetra_conformance.conformance.reference_impl.tcp_server import start_tcp_thread
    server, (host, port), stop = start_tcp_thread(faults={"len-off-by-one"}, quiet=True)
    out = tmp_path / "tcp.mcap"
    proc = subprocess.Popen([sys.executable, "-m", "tetra_conformance", "record", "tcp", "--target",
                             f"{host}:{port}", "--decoded", "-o", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        lh, lp = proc.stdout.readline().split()[-1].rsplit(":", 1)
        with socket.create_connection((lh, int(lp)), timeout=3) as c:
            c.sendall(b"DS,2,1,STATUS,XX")
            assert c.recv(4096).endswith(b",XX")
        time.sleep(0.2)
    finally:
        proc.send_signal(signal.SIGINT)
        assert proc.wait(10) == 0
        stop()
    with open(out, "rb") as fh:
        msgs = [(ch.topic, json.loads(m.data)) for _, ch, m in make_reader(fh).iter_messages()
                if ch.topic.endswith(("decoded", "violations"))]
    decoded = [m for t, m in msgs if t == "/tetra/tcp/0/decoded"]
    assert [(m["direction"], m["command"]) for m in decoded] == [("client_to_module", "STATUS"),
                                                                 ("module_to_client", "STATUS")]
    violations = [m for t, m in msgs if t == "/tetra/tcp/0/violations"]
    assert violations and violations[0]["command"] == "STATUS"  # the LEN one too many, named
