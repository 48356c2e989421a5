"""Frames for one address sent together: several MAVLink frames per UDP datagram.

A link serving many vehicles behind one address (a simulator shard on one shared port, a
MAVLink router) sends each of them a set point every control step. One datagram per frame costs
the link a ``sendto`` and the far side a wake-up, a ``recvfrom`` and a dispatch per frame; at
1000 vehicles those per-datagram costs were a large share of both processes. MAVLink needs no
framing from UDP (a receiver parses a datagram byte by byte, frame after frame, as it parses a
serial stream), so the frames one flush of the link sends to one address go in as few datagrams
as fit, in their order.

The size limit is :data:`PACKED_DATAGRAM_BYTES`, 1000 bytes: PX4 on NuttX (flight controllers
with Ethernet) reads each UDP datagram into a 1000-byte buffer (``MavlinkReceiver::Run`` in
``src/modules/mavlink/mavlink_receiver.cpp``; 8000 in SITL), so a longer datagram would be cut
short there. A single frame is at most 280 bytes, so every frame fits.

Nothing waits: only what one flush already had to send is packed (the link's
:meth:`~links.mavlink.link.MavlinkLink.batched` lets a caller put a whole control step's set
points into one flush).
"""

from __future__ import annotations

from collections.abc import Callable

from links.mavlink.outputs import Transmit
from links.mavlink.transports import Address

__all__ = ["PACKED_DATAGRAM_BYTES", "DatagramPacker"]

PACKED_DATAGRAM_BYTES = 1000  # PX4 (NuttX) reads a UDP datagram into 1000 bytes

Send = Callable[[bytes, Address | None], bool]
Report = Callable[[Transmit, bool], None]


class DatagramPacker:
    """Collects one flush's single-address :class:`Transmit` items, then sends each address's
    frames in datagrams of at most ``limit`` bytes, and reports every item's outcome (the
    outcome of the datagram that carried it)."""

    def __init__(self, limit: int = PACKED_DATAGRAM_BYTES) -> None:
        if limit <= 0:
            raise ValueError(f"limit must be > 0 bytes, got {limit}")
        self.limit = limit
        self._pending: dict[Address | None, list[Transmit]] = {}
        self.datagrams = 0  # sent so far (for benches and tests)
        self.frames = 0

    def __bool__(self) -> bool:
        return bool(self._pending)

    def add(self, tx: Transmit) -> bool:
        """Hold ``tx`` for :meth:`send`; False (not held) unless it goes to exactly one
        address."""
        if len(tx.addrs) != 1:
            return False
        self._pending.setdefault(tx.addrs[0], []).append(tx)
        return True

    def send(self, send: Send, report: Report) -> None:
        """Send everything held (per address in order) through ``send``; ``report`` each."""
        pending, self._pending = self._pending, {}
        limit = self.limit
        for addr, items in pending.items():
            start, size = 0, 0
            for k, tx in enumerate(items):
                n = len(tx.data)
                if k > start and size + n > limit:
                    self._one(send, report, addr, items[start:k])
                    start, size = k, 0
                size += n
            self._one(send, report, addr, items[start:])

    def _one(self, send: Send, report: Report, addr: Address | None,
             items: list[Transmit]) -> None:
        data = items[0].data if len(items) == 1 else b"".join(tx.data for tx in items)
        ok = send(data, addr)
        self.datagrams += 1
        self.frames += len(items)
        for tx in items:
            report(tx, ok)
