#!/usr/bin/env python3
"""A TCP forwarder that adds a fixed delay, changeable at run time: netem's `delay` for kernels
without sch_netem (this harness machine's kernel has none).

    python delay_proxy.py --listen 0.0.0.0:7447 --target router:7447 --control /tmp/delay_ms

Bytes from the client (an agent) reach the target (the router) `delay` ms after they arrived,
in order; the reverse direction is forwarded at once unless --both. Write a number of ms into
the control file to change the delay (polled every 100 ms); `0` turns it off. Standard library
only, so it runs in any image with Python 3.
"""

from __future__ import annotations

import argparse
import asyncio
import os
import time

DELAY_S = 0.0


def _hostport(s: str) -> tuple[str, int]:
    host, _, port = s.rpartition(":")
    return host or "0.0.0.0", int(port)


async def _watch(path: str | None, initial_ms: float) -> None:
    global DELAY_S
    DELAY_S = initial_ms / 1000.0
    last = None
    while path:
        try:
            st = os.stat(path).st_mtime_ns
            if st != last:
                last = st
                with open(path) as f:
                    txt = f.read().strip()
                DELAY_S = max(0.0, float(txt or 0) / 1000.0)
                print(f"delay_proxy: delay now {DELAY_S * 1000:.0f} ms", flush=True)
        except FileNotFoundError:
            pass
        except ValueError as e:
            print(f"delay_proxy: bad control value: {e}", flush=True)
        await asyncio.sleep(0.1)


async def _pump(reader: asyncio.StreamReader, writer: asyncio.StreamWriter, delayed: bool) -> None:
    q: asyncio.Queue[tuple[float, bytes]] = asyncio.Queue()

    async def feed() -> None:
        while True:
            data = await reader.read(65536)
            q.put_nowait((time.monotonic() + (DELAY_S if delayed else 0.0), data))
            if not data:
                return

    async def drain() -> None:
        while True:
            due, data = await q.get()
            wait = due - time.monotonic()
            if wait > 0:
                await asyncio.sleep(wait)
            if not data:
                writer.close()
                return
            writer.write(data)
            await writer.drain()

    try:
        await asyncio.gather(feed(), drain())
    except (ConnectionError, OSError):
        pass
    finally:
        writer.close()


async def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--listen", default="0.0.0.0:7447")
    ap.add_argument("--target", required=True)
    ap.add_argument("--delay-ms", type=float, default=0.0)
    ap.add_argument("--control", default=None, help="file holding the delay in ms (polled)")
    ap.add_argument("--both", action="store_true", help="delay the reverse direction too")
    a = ap.parse_args()
    thost, tport = _hostport(a.target)

    async def handle(cr: asyncio.StreamReader, cw: asyncio.StreamWriter) -> None:
        try:
            tr, tw = await asyncio.open_connection(thost, tport)
        except OSError as e:
            print(f"delay_proxy: target {a.target} unreachable: {e}", flush=True)
            cw.close()
            return
        print(f"delay_proxy: {cw.get_extra_info('peername')} -> {a.target}", flush=True)
        await asyncio.gather(_pump(cr, tw, True), _pump(tr, cw, a.both))

    lhost, lport = _hostport(a.listen)
    server = await asyncio.start_server(handle, lhost, lport)
    print(f"delay_proxy: {a.listen} -> {a.target}, delay {a.delay_ms} ms, control {a.control}", flush=True)
    async with server:
        await asyncio.gather(server.serve_forever(), _watch(a.control, a.delay_ms))


if __name__ == "__main__":
    try:
        asyncio.run(main())
    except KeyboardInterrupt:
        pass
