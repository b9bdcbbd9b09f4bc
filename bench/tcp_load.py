"""Load on the reference TCP module: N concurrent clients, each sending M STATUS requests one at
a time over its own connection; every answer is checked.

    python bench/tcp_load.py [--clients 100] [--requests 1000]
"""
from __future__ import annotations

import argparse
import asyncio
import time

from tetra_conformance.conformance.reference_impl.tcp_server import start_tcp_thread
from tetra_conformance.spec.tcp_module import tcp_grammar


async def client(addr, n, lat, errors):
    g = tcp_grammar()
    reader, writer = await asyncio.open_connection(*addr)
    for _ in range(n):
        t0 = time.perf_counter()
        writer.write(b"DS,2,1,STATUS,XX")
        answer = await reader.readuntil(b",XX")
        lat.append(time.perf_counter() - t0)
        d = g.decode(answer)
        if d.command != "STATUS" or d.errors:
            errors.append(answer)
    writer.close()


async def run(addr, clients, requests):
    lat, errors = [], []
    t0 = time.perf_counter()
    await asyncio.gather(*(client(addr, requests, lat, errors) for _ in range(clients)))
    return time.perf_counter() - t0, sorted(lat), errors


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--clients", type=int, default=100)
    ap.add_argument("--requests", type=int, default=1000)
    args = ap.parse_args()
    _, addr, stop = start_tcp_thread()
    try:
        dt, lat, errors = asyncio.run(run(addr, args.clients, args.requests))
    finally:
        stop()
    total = args.clients * args.requests
    q = lambda f: lat[min(len(lat) - 1, int(f * len(lat)))] * 1e3  # noqa: E731
    print(f"{args.clients} clients x {args.requests} STATUS = {total:,} requests in {dt:.2f} s: "
          f"{total / dt:,.0f} requests/s")
    print(f"latency ms: p50 {q(0.5):.2f}  p90 {q(0.9):.2f}  p99 {q(0.99):.2f}  max {lat[-1] * 1e3:.2f}")
    print(f"answered correctly: {len(lat) - len(errors):,} of {total:,}")
    if errors or len(lat) != total:
        raise SystemExit(1)


if __name__ == "__main__":
    main()
