"""The delaying TCP relay between the robots' namespaces and the router (there is no netem).

``python -m coordinator.runtime.delay_relay --listen IP:PORT --upstream 127.0.0.1:P --subnet-prefix
10.231.S. --first-host 10 --seed N`` listens on the bridge address of a run's network
(``coordinator.runtime.netns``); every robot dials it instead of the router. For each accepted
connection it opens one to the upstream router and pumps bytes both ways. The robot is known by
the connection's source address (``prefix + (first_host + k)`` is robot k).

Contract:

- **Transparent.** Bytes are forwarded unchanged and, per connection and direction, in order;
  TLS passes through (the robot's TLS session is with the router). EOF is forwarded after the
  bytes queued before it; an error on either side closes both. If the router cannot be reached
  the robot's connection is closed (its zenoh retries). Sockets are TCP_NODELAY (asyncio's
  default).
- **Delay.** While a delay ``(mean, jitter)`` is set for robot k, every chunk read from either
  side of k's connections is written ``d = mean + U(-jitter, +jitter)`` ms after it was read
  (``random.Random(seed * 7919 + k)``: seeded, one stream per robot, drawn per chunk) but never
  before the previous chunk of that direction: the realised delay is ``max(d, previous due)``,
  so order is kept and a chunk may wait longer than drawn. Both directions are delayed by their
  own draws (one-way delay, like netem on both ends). A chunk is what one ``read`` returned.
  Without a delay, chunks go through at once. TCP on either leg sees only its own short RTT:
  loss below the relay (``coordinator.runtime.netfaults``) is recovered on the robot's leg.
- **Backpressure.** At most ``QUEUE_CAP`` bytes wait per direction; reading pauses beyond.
- **Control** (one JSON object per line on stdin, one reply line on stdout):
  ``{"op": "delay", "id": F, "robots": [k...], "mean_ms": m, "jitter_ms": j}`` starts fault F;
  ``{"op": "clear", "id": F}`` ends it and replies ``{"id": F, "stats": {...}}``; ``{"op":
  "stats"}`` replies the totals per robot. Overlapping delay faults on one robot: the latest
  started applies; clearing it falls back to the one before. ``stats`` of a fault: ``chunks``,
  ``bytes`` (delayed by it), ``drawn_mean_ms``, ``realised_mean_ms``/``_p50_ms``/``_p99_ms``
  (write time minus read time, so scheduling lateness of this process counts too), per
  direction (``to_router``, ``to_robot``) and in total.
- Prints ``READY IP:PORT`` once listening; stops on SIGTERM, on EOF of stdin, or when its parent
  dies (``wire.lifecycle``). It runs at nice ``NICE`` (-10): it stands for the wire, so a busy
  machine should delay the robots, not their links (at 25 robots it used ~10 % of one core).

``RelayClient`` starts and drives one from the coordinator.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import queue
import random
import signal
import subprocess
import sys
import threading
from pathlib import Path
from typing import Optional

QUEUE_CAP = 1 << 20
READ_SIZE = 1 << 16
HIST_MS = 10_000
NICE = -10  # scheduling priority (root: the network layer runs only as root)
HALF_OPEN_GRACE_S = 10.0  # after one direction of a connection ends, the other may finish within this  # 1 ms bins for percentiles, the last one holds everything above


class _DelayStats:
    def __init__(self) -> None:
        self.chunks = 0
        self.bytes = 0
        self.drawn_ms = 0.0
        self.real_ms = 0.0
        self.hist: dict[int, int] = {}

    def add(self, nbytes: int, drawn_ms: float, real_ms: float) -> None:
        self.chunks += 1
        self.bytes += nbytes
        self.drawn_ms += drawn_ms
        self.real_ms += real_ms
        b = min(int(real_ms), HIST_MS)
        self.hist[b] = self.hist.get(b, 0) + 1

    def percentile(self, q: float) -> Optional[float]:
        if not self.chunks:
            return None
        rank, seen = q * self.chunks, 0
        for b in sorted(self.hist):
            seen += self.hist[b]
            if seen >= rank:
                return b + 0.5
        return None  # pragma: no cover

    def summary(self) -> dict:
        n = max(self.chunks, 1)
        return {"chunks": self.chunks, "bytes": self.bytes,
                "drawn_mean_ms": round(self.drawn_ms / n, 3) if self.chunks else None,
                "realised_mean_ms": round(self.real_ms / n, 3) if self.chunks else None,
                "realised_p50_ms": self.percentile(0.5), "realised_p99_ms": self.percentile(0.99)}

    def merge(self, other: "_DelayStats") -> None:
        self.chunks += other.chunks
        self.bytes += other.bytes
        self.drawn_ms += other.drawn_ms
        self.real_ms += other.real_ms
        for b, c in other.hist.items():
            self.hist[b] = self.hist.get(b, 0) + c


class _Fault:
    def __init__(self, fid: str, robots: list[int], mean_ms: float, jitter_ms: float):
        self.fid, self.robots, self.mean_ms, self.jitter_ms = fid, robots, mean_ms, jitter_ms
        self.stats = {"to_router": _DelayStats(), "to_robot": _DelayStats()}


class Relay:
    """The relay's state: delay faults per robot, totals, open connections (module doc)."""

    def __init__(self, upstream: tuple[str, int], prefix: str, first_host: int, seed: int):
        self.upstream, self.prefix, self.first_host, self.seed = upstream, prefix, first_host, seed
        self.active: dict[int, list[_Fault]] = {}  # robot -> faults in start order
        self.faults: dict[str, _Fault] = {}
        self.rngs: dict[int, random.Random] = {}
        self.totals: dict[int, dict[str, int]] = {}
        self.conns: set[asyncio.Task] = set()

    def robot_of(self, ip: str) -> int:
        if ip.startswith(self.prefix):
            try:
                return int(ip[len(self.prefix):]) - self.first_host
            except ValueError:
                pass
        return -1

    def draw(self, robot: int) -> tuple[float, Optional[_Fault]]:
        """The delay of the next chunk of ``robot`` in ms and the fault it is due to."""
        faults = self.active.get(robot)
        if not faults:
            return 0.0, None
        f = faults[-1]
        rng = self.rngs.setdefault(robot, random.Random(self.seed * 7919 + robot))
        d = f.mean_ms + (rng.uniform(-f.jitter_ms, f.jitter_ms) if f.jitter_ms > 0 else 0.0)
        return max(d, 0.0), f

    def count(self, robot: int, key: str, n: int = 1) -> None:
        t = self.totals.setdefault(robot, {})
        t[key] = t.get(key, 0) + n

    # -- control -------------------------------------------------------------------------------
    def control(self, msg: dict) -> dict:
        op = msg.get("op")
        if op == "delay":
            f = _Fault(str(msg["id"]), [int(r) for r in msg["robots"]], float(msg["mean_ms"]),
                       float(msg.get("jitter_ms", 0.0)))
            self.faults[f.fid] = f
            for r in f.robots:
                self.active.setdefault(r, []).append(f)
            return {"id": f.fid, "ok": True}
        if op == "clear":
            f = self.faults.pop(str(msg["id"]), None)
            if f is None:
                return {"id": msg.get("id"), "ok": False, "error": "no such fault"}
            for r in f.robots:
                lst = self.active.get(r, [])
                if f in lst:
                    lst.remove(f)
            total = _DelayStats()
            for s in f.stats.values():
                total.merge(s)
            return {"id": f.fid, "ok": True, "stats": {"mean_ms": f.mean_ms, "jitter_ms": f.jitter_ms,
                                                       **total.summary(),
                                                       **{k: s.summary() for k, s in f.stats.items()}}}
        if op == "stats":
            return {"ok": True, "totals": {str(r): t for r, t in sorted(self.totals.items())},
                    "connections_open": len(self.conns)}
        return {"ok": False, "error": f"unknown op {op!r}"}

    # -- connections ---------------------------------------------------------------------------
    async def handle(self, down_r: asyncio.StreamReader, down_w: asyncio.StreamWriter) -> None:
        task = asyncio.current_task()
        self.conns.add(task)
        peer = down_w.get_extra_info("peername") or ("?", 0)
        robot = self.robot_of(peer[0])
        self.count(robot, "connections")
        up_w = None
        try:
            try:
                up_r, up_w = await asyncio.wait_for(asyncio.open_connection(*self.upstream), timeout=3.0)
            except (OSError, asyncio.TimeoutError):
                self.count(robot, "upstream_failures")
                return
            pumps = [asyncio.create_task(self._pump(robot, down_r, up_w, "to_router")),
                     asyncio.create_task(self._pump(robot, up_r, down_w, "to_robot"))]
            try:
                done, pending = await asyncio.wait(pumps, return_when=asyncio.FIRST_COMPLETED)
                if pending:  # one side ended: the other gets a grace, then both close
                    done2, pending = await asyncio.wait(pending, timeout=HALF_OPEN_GRACE_S)
                    done |= done2
                for t in done:
                    t.exception()  # retrieved: a reset is an ordinary end here
            finally:
                for t in pumps:
                    t.cancel()
        except (OSError, asyncio.IncompleteReadError):
            pass
        except asyncio.CancelledError:  # shutdown: the connection just ends (asyncio's stream
            pass                        # callback would report a cancelled handler as an error)
        finally:
            for w in (down_w, up_w):
                if w is not None:
                    w.close()
            self.conns.discard(task)

    async def _pump(self, robot: int, reader: asyncio.StreamReader, writer: asyncio.StreamWriter,
                    direction: str) -> None:
        loop = asyncio.get_running_loop()
        q: asyncio.Queue = asyncio.Queue()
        queued = [0]
        room = asyncio.Event()
        room.set()

        async def write_side() -> None:
            try:
                await write_loop()
            except BaseException:
                reader.feed_eof()  # the reading side stops too
                room.set()
                raise

        async def write_loop() -> None:
            while True:
                item = await q.get()
                if item is None:
                    try:
                        writer.write_eof()
                    except (OSError, RuntimeError):
                        pass
                    return
                due, data, read_at, drawn, fault = item
                wait = due - loop.time()
                if wait > 0:
                    await asyncio.sleep(wait)
                writer.write(data)
                queued[0] -= len(data)
                if queued[0] <= QUEUE_CAP:
                    room.set()
                if fault is not None:
                    fault.stats[direction].add(len(data), drawn, (loop.time() - read_at) * 1000.0)
                if q.empty():
                    await writer.drain()

        writer_task = asyncio.create_task(write_side())
        last_due = 0.0
        try:
            while True:
                await room.wait()
                data = await reader.read(READ_SIZE)
                if not data:
                    break
                now = loop.time()
                drawn, fault = self.draw(robot)
                due = max(now + drawn / 1000.0, last_due)
                last_due = due
                self.count(robot, f"bytes_{direction}", len(data))
                queued[0] += len(data)
                if queued[0] > QUEUE_CAP:
                    room.clear()
                q.put_nowait((due, data, now, drawn, fault))
            q.put_nowait(None)
            await writer_task
        except BaseException:
            writer_task.cancel()
            raise


async def _serve(args: argparse.Namespace) -> int:
    host, port = args.listen.rsplit(":", 1)
    up_host, up_port = args.upstream.rsplit(":", 1)
    relay = Relay((up_host, int(up_port)), args.subnet_prefix, args.first_host, args.seed)
    server = await asyncio.start_server(relay.handle, host, int(port), reuse_address=True)
    bound = server.sockets[0].getsockname()
    loop = asyncio.get_running_loop()
    stop = asyncio.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(sig, stop.set)

    def read_stdin() -> None:
        for line in sys.stdin:
            line = line.strip()
            if line:
                loop.call_soon_threadsafe(answer, line)
        loop.call_soon_threadsafe(stop.set)

    def answer(line: str) -> None:
        try:
            reply = relay.control(json.loads(line))
        except (ValueError, KeyError, TypeError) as exc:
            reply = {"ok": False, "error": f"{type(exc).__name__}: {exc}"}
        sys.stdout.write(json.dumps(reply) + "\n")
        sys.stdout.flush()

    threading.Thread(target=read_stdin, name="control", daemon=True).start()
    print(f"READY {bound[0]}:{bound[1]}", flush=True)
    await stop.wait()
    server.close()
    for t in list(relay.conns):
        t.cancel()
    return 0


def main(argv: Optional[list[str]] = None) -> int:
    p = argparse.ArgumentParser(prog="python -m coordinator.runtime.delay_relay", description=__doc__.split("\n")[0])
    p.add_argument("--listen", required=True, help="IP:PORT (PORT 0: any free one)")
    p.add_argument("--upstream", required=True, help="the router, IP:PORT")
    p.add_argument("--subnet-prefix", required=True, help="e.g. 10.231.7. (robot k is prefix + first-host + k)")
    p.add_argument("--first-host", type=int, default=10)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    from wire.lifecycle import watch_parent

    watch_parent()
    try:  # the relay stands for the wire: a busy machine should starve the robots, not it
        os.setpriority(os.PRIO_PROCESS, 0, NICE)
    except OSError:
        pass
    return asyncio.run(_serve(args))


class RelayClient:
    """A relay child process and its control channel (module doc). ``stop`` reaps it."""

    def __init__(self, listen_ip: str, upstream: str, subnet_prefix: str, first_host: int, seed: int,
                 log_path: Path, start_timeout_s: float = 20.0):
        self._log = open(log_path, "wb")
        env = dict(os.environ, SHOAL_PARENT_PID=str(os.getpid()))
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "coordinator.runtime.delay_relay", "--listen", f"{listen_ip}:0",
             "--upstream", upstream, "--subnet-prefix", subnet_prefix, "--first-host", str(first_host),
             "--seed", str(seed)],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=self._log, start_new_session=True, env=env)
        self._lines: "queue.Queue[Optional[bytes]]" = queue.Queue()
        first = self._read_first(start_timeout_s)
        if not first.startswith(b"READY "):
            self.stop()
            raise RuntimeError(f"delay relay did not start (see {log_path})")
        self.address = first.split()[1].decode()
        threading.Thread(target=self._pump, daemon=True).start()
        self._lock = threading.Lock()

    def _read_first(self, timeout_s: float) -> bytes:
        out: list[bytes] = []
        t = threading.Thread(target=lambda: out.append(self.proc.stdout.readline()), daemon=True)
        t.start()
        t.join(timeout_s)
        return out[0] if out else b""

    def _pump(self) -> None:
        for line in self.proc.stdout:
            self._lines.put(line)
        self._lines.put(None)

    def request(self, msg: dict, timeout_s: float = 5.0) -> dict:
        with self._lock:
            if self.proc.poll() is not None:
                return {"ok": False, "error": "relay exited"}
            try:
                self.proc.stdin.write((json.dumps(msg) + "\n").encode())
                self.proc.stdin.flush()
            except (BrokenPipeError, OSError) as exc:
                return {"ok": False, "error": f"relay control: {exc}"}
            try:
                line = self._lines.get(timeout=timeout_s)
            except queue.Empty:
                return {"ok": False, "error": "relay did not answer"}
            if line is None:
                return {"ok": False, "error": "relay exited"}
            return json.loads(line)

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=3)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        try:
            self.proc.stdin.close()
        except OSError:
            pass
        self._log.close()


if __name__ == "__main__":
    sys.exit(main())
