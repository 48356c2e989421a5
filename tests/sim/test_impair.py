"""The impairment proxy (sim/impair.py, `gcs impair`): its scheduler, its arguments, many routes
on real loopback sockets, and the command as a process that stops cleanly."""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import random
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from sim.impair import Impairment, ImpairProxy, Route, Scheduler, parse_address, routes
from tests.support.aio import run, until

ROOT = Path(__file__).resolve().parents[2]


def test_scheduler_drops_delays_and_reorders_as_told() -> None:
    s = Scheduler(
        Impairment(loss=0.2, jitter_ms=50.0, reorder=0.05, duplicate=0.01), random.Random(1)
    )
    departures = []
    for k in range(20000):
        departures.extend((t, held, k) for t, held in s.admit(k * 0.001))
    st = s.stats
    assert st.received == 20000
    assert abs(st.dropped / st.received - 0.2) < 0.015
    assert abs(st.reordered / (st.received - st.dropped) - 0.05) < 0.01
    assert 0 < st.duplicated < 400
    in_order = [(t, k) for t, held, k in departures if not held]
    assert all(b[0] >= a[0] for a, b in itertools.pairwise(in_order))
    delays = [t - k * 0.001 for t, held, k in departures if not held]
    assert min(delays) >= 0.0 and max(delays) <= 0.2  # queueing can add to the 50 ms
    held = [t - k * 0.001 for t, h, k in departures if h]
    assert min(held) >= 0.05 and max(held) <= 0.1
    # The same seed gives the same fate, datagram for datagram.
    again = Scheduler(s.impairment, random.Random(1))
    first = [again.admit(k * 0.001) for k in range(100)]
    s2 = Scheduler(s.impairment, random.Random(1))
    assert first == [s2.admit(k * 0.001) for k in range(100)]


def test_proxy_arguments_are_checked() -> None:
    assert parse_address("127.0.0.1:14540") == ("127.0.0.1", 14540)
    for bad in ("14540", "127.0.0.1:x", "127.0.0.1:70000", ":5"):
        with pytest.raises(ValueError):
            parse_address(bad)
    table = routes([("127.0.0.1", 24540)], [("127.0.0.1", 14540)], count=3)
    assert [(r.listen[1], r.forward[1]) for r in table] == [
        (24540, 14540),
        (24541, 14541),
        (24542, 14542),
    ]
    with pytest.raises(ValueError, match="pairs"):
        routes([("127.0.0.1", 1)], [], 1)
    with pytest.raises(ValueError, match="probability"):
        Impairment(loss=1.5)
    with pytest.raises(ValueError, match="duration"):
        Impairment(jitter_ms=-1)


def _echo_server() -> tuple[subprocess.Popen, int]:
    code = (
        "import socket,sys\n"
        "s=socket.socket(socket.AF_INET,socket.SOCK_DGRAM);s.bind(('127.0.0.1',0))\n"
        "print(s.getsockname()[1],flush=True)\n"
        "while True:\n"
        "    d,a=s.recvfrom(2048);s.sendto(d,a)\n"
    )
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    return proc, int(proc.stdout.readline())


def test_gcs_impair_runs_as_a_process_and_stops_cleanly() -> None:
    """`gcs impair` between a client and an echo server: 30 % loss on the way out only, two
    routes; SIGINT stops it with status 0 and its counts."""
    echo, port = _echo_server()
    proxy = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "gcs.cli.main",
            "impair",
            "--listen",
            "127.0.0.1:0",
            "--listen",
            "127.0.0.1:0",
            "--forward",
            f"127.0.0.1:{port}",
            "--forward",
            f"127.0.0.1:{port}",
            "--loss-fwd",
            "0.3",
            "--seed",
            "7",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=ROOT,
    )
    try:
        assert proxy.stdout is not None
        lines = []
        while not lines or lines[-1] != "Ctrl-C stops.":
            line = proxy.stdout.readline()
            assert line, proxy.stderr.read() if proxy.stderr else ""
            lines.append(line.strip())
        listen = [int(x.split()[0].rsplit(":", 1)[1]) for x in lines if "->" in x]
        assert len(listen) == 2 and all(listen)
        got = 0
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.setblocking(False)  # read as we go: 400 echoes would overflow the buffer
            deadline = time.monotonic() + 30.0
            for k in range(400):
                s.sendto(b"%d" % k, ("127.0.0.1", listen[k % 2]))
                time.sleep(0.001)
                with contextlib.suppress(BlockingIOError):
                    while True:
                        s.recv(64)
                        got += 1
            s.settimeout(0.5)
            with contextlib.suppress(TimeoutError):
                while time.monotonic() < deadline:
                    s.recv(64)
                    got += 1
        assert 200 <= got <= 340, got  # about 70 % of 400 come back
        proxy.send_signal(signal.SIGINT)
        out, err = proxy.communicate(timeout=20)
        assert proxy.returncode == 0, err
        assert "fwd (client -> forward): received 400" in out
        assert f"rev (forward -> client): received {got}, dropped 0" in out
        assert "proxy stopped" in out and "Traceback" not in err
    finally:
        for p in (proxy, echo):
            if p.poll() is None:
                p.kill()
            p.wait(timeout=10)
    # A taken port is one line, status 2.
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:
        taken.bind(("127.0.0.1", 0))
        busy = taken.getsockname()[1]
        proc = subprocess.run(
            [
                sys.executable,
                "-m",
                "gcs.cli.main",
                "impair",
                "--listen",
                f"127.0.0.1:{busy}",
                "--forward",
                "127.0.0.1:9",
                "--duration",
                "1",
            ],
            capture_output=True,
            text=True,
            cwd=ROOT,
            timeout=30,
        )
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.startswith(f"gcs: UDP port 127.0.0.1:{busy} (gcs impair --listen) is "
                                  "already in use"), proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1


class _Echo(asyncio.DatagramProtocol):
    """Answers every datagram with its own tag and the datagram."""

    def __init__(self, tag: bytes) -> None:
        self.tag = tag
        self.transport: asyncio.DatagramTransport | None = None

    def connection_made(self, transport) -> None:
        self.transport = transport

    def datagram_received(self, data: bytes, addr) -> None:
        assert self.transport is not None
        self.transport.sendto(self.tag + b":" + data, addr)


class _Client(asyncio.DatagramProtocol):
    def __init__(self) -> None:
        self.got: list[bytes] = []

    def datagram_received(self, data: bytes, addr) -> None:
        self.got.append(data)


def test_many_routes_stay_apart_and_close_drops_what_is_pending() -> None:
    """8 routes (8 vehicles), each to its own echo server: every answer comes back through its
    own route only, in order when nothing is reordered; close() with datagrams still delayed
    discards them, and every port is free again."""

    async def scenario() -> None:
        loop = asyncio.get_running_loop()
        echoes = []
        for k in range(8):
            t, _ = await loop.create_datagram_endpoint(
                lambda k=k: _Echo(b"%d" % k), local_addr=("127.0.0.1", 0)
            )
            echoes.append(t)
        table = [
            Route(("127.0.0.1", 0), ("127.0.0.1", t.get_extra_info("sockname")[1])) for t in echoes
        ]
        proxy = ImpairProxy(table, Impairment(jitter_ms=20.0), seed=3)
        await proxy.start()
        listen = proxy.listen_addresses
        clients = []
        for _ in range(8):
            t, c = await loop.create_datagram_endpoint(_Client, local_addr=("127.0.0.1", 0))
            clients.append((t, c))
        for n in range(50):
            for k, (t, _) in enumerate(clients):
                t.sendto(b"%d" % n, listen[k])
            await asyncio.sleep(0.002)
        await until(lambda: all(len(c.got) == 50 for _, c in clients), 10.0, "the echoes")
        for k, (_, c) in enumerate(clients):
            assert c.got == [b"%d:%d" % (k, n) for n in range(50)]  # its own, in order
        assert proxy.stats()["fwd"].sent == proxy.stats()["rev"].sent == 400
        # Datagrams held for a while when the proxy closes are dropped, not sent afterwards.
        slow = ImpairProxy(table[:1], Impairment(delay_ms=500.0), seed=0)
        await slow.start()
        before = len(clients[0][1].got)
        for _ in range(10):
            clients[0][0].sendto(b"late", slow.listen_addresses[0])
        await until(lambda: slow.stats()["fwd"].received == 10, 5.0, "the slow proxy")
        await slow.close()
        await proxy.close()
        await asyncio.sleep(0.7)
        assert slow.stats()["fwd"].discarded_at_close == 10 and slow.stats()["fwd"].sent == 0
        assert len(clients[0][1].got) == before
        for host, port in [*listen, *slow.listen_addresses]:
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                s.bind((host, port))  # free again
        for t in echoes + [t for t, _ in clients]:
            t.close()

    run(scenario(), 60.0)
