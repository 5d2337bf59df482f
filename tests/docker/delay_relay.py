"""``python delay_relay.py LISTEN_PORT TARGET_HOST TARGET_PORT DELAY_MS JITTER_MS``: a TCP relay adding latency.

Wi-Fi-like latency where ``tc netem`` is missing: every chunk is held
DELAY_MS +- JITTER_MS (normal, clipped at 0) in each direction, order kept
(a chunk never overtakes the one before it, as on one TCP stream). Listens on
127.0.0.1 only. Prints READY once listening.
"""

from __future__ import annotations

import asyncio
import random
import signal
import sys
import time


async def pump(reader: asyncio.StreamReader, writer: asyncio.StreamWriter, delay_s: float, jitter_s: float,
               rng: random.Random) -> None:
    queue: asyncio.Queue[tuple[float, bytes]] = asyncio.Queue()

    async def release() -> None:
        while True:
            due, data = await queue.get()
            if not data:
                break
            wait = due - time.monotonic()
            if wait > 0:
                await asyncio.sleep(wait)  # not a wait: the latency this relay adds is its job
            writer.write(data)
            await writer.drain()
        writer.close()

    sender = asyncio.create_task(release())
    last = 0.0
    try:
        while data := await reader.read(65536):
            last = max(last, time.monotonic() + max(0.0, rng.gauss(delay_s, jitter_s)))
            queue.put_nowait((last, data))
    except (ConnectionError, OSError):
        pass
    queue.put_nowait((0.0, b""))
    await sender


async def main() -> None:
    listen_port, host, port, delay_ms, jitter_ms = sys.argv[1:]
    delay_s, jitter_s = float(delay_ms) / 1e3, float(jitter_ms) / 1e3
    rng = random.Random(0)

    async def handle(r_in: asyncio.StreamReader, w_in: asyncio.StreamWriter) -> None:
        try:
            r_out, w_out = await asyncio.open_connection(host, int(port))
        except OSError:
            w_in.close()
            return
        await asyncio.gather(pump(r_in, w_out, delay_s, jitter_s, rng), pump(r_out, w_in, delay_s, jitter_s, rng),
                             return_exceptions=True)

    server = await asyncio.start_server(handle, "127.0.0.1", int(listen_port))
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(sig, stop.set)
    print("READY", flush=True)
    async with server:
        await stop.wait()


if __name__ == "__main__":
    asyncio.run(main())
