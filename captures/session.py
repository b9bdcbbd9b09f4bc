"""Sessions with a reference board model on a simulated line, written straight to a capture
(samples, benchmarks): no pty, no real time; the line's wire time is added to every byte."""
from __future__ import annotations

from tetra_conformance.spec.framing import BYTE_TIME


def model_session(writer, link, model, requests, start_ns=1_700_000_000 * 10**9, gap_s=0.002,
                  latency_s=0.0005):
    """Send each request to `model` (a sans-I/O BoardModel) and record both directions as a host
    on a 115200-baud line would see them. Returns the simulated end time in seconds."""
    now = 0.0
    for req in requests:
        writer.add(link, "host_to_board", req, start_ns + int(now * 1e9))
        arrived = now + len(req) * BYTE_TIME
        model.receive(req, arrived)
        t = arrived + latency_s
        out = model.poll(t)
        if not out and model.next_deadline() is not None:
            t = max(t, model.next_deadline())
            out = model.poll(t)
        if out:
            t += len(out) * BYTE_TIME  # the host has it when its last byte is in
            writer.add(link, "board_to_host", out, start_ns + int(t * 1e9))
        now = t + gap_s
    return now


def tcp_session(writer, robot, requests, link="tcp/0", start_ns=1_700_000_000 * 10**9,
                gap_s=0.01, latency_s=0.001):
    """Send each TCP request to a sans-I/O TcpRobot and record both directions."""
    now = 0.0
    for req in requests:
        writer.add(link, "client_to_module", req, start_ns + int(now * 1e9))
        out = robot.handle(req, now)
        now += latency_s
        if out:
            writer.add(link, "module_to_client", out, start_ns + int(now * 1e9))
        now += gap_s
    return now
