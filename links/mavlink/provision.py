"""Installing a signing key on a vehicle: SETUP_SIGNING (message 256), then proof that it took.

The spec (https://mavlink.io/en/guide/message_signing.html#secret_key) shares keys with
SETUP_SIGNING "over a secure link like USB or wired Ethernet": run :func:`install_key` over a
channel you trust (a cable, loopback to a simulator), not over a radio anyone can hear, since the
message carries the key in clear. It has no acknowledgement, so success is proven instead: the
vehicle's next HEARTBEAT must carry a valid signature made with the new key.

1. Open the URI's transport. On ``udpin`` the vehicle's address is learnt from its frames (those
   signed with ``current``, when the vehicle already has a key); the others send at once.
2. Send SETUP_SIGNING (target: the vehicle's autopilot; initial timestamp: now) every
   ``resend_s`` until a HEARTBEAT of the vehicle verifies with the new key, or ``timeout_s``.
   Unsigned when the vehicle has no key yet; signed with ``current`` when it has one (a vehicle
   that signs accepts SETUP_SIGNING only signed with its current key: otherwise anyone on the
   link could replace it).

The frame carrying the key is never logged; a key is shown by its fingerprint only.
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections.abc import Hashable
from dataclasses import dataclass

from links.mavlink.framing import Frame, FrameParser, mcrf4xx
from links.mavlink.messages import Encoder, crc_extras, mavlink
from links.mavlink.options import parse_endpoint
from links.mavlink.signing import SigningKey, SigningState, timestamp_at
from links.mavlink.transports import Transport, make_transport

__all__ = ["PROVISION_LINK_ID", "InstallReport", "ProvisionError", "install_key"]

# The link id of the installer's own (signed) frames: a stream of its own at the vehicle, apart
# from the link's (link id 0), so neither one's timestamps can make the other's look replayed.
PROVISION_LINK_ID = 254
HEARTBEAT = mavlink.MAVLINK_MSG_ID_HEARTBEAT
SETUP_SIGNING = mavlink.MAVLINK_MSG_ID_SETUP_SIGNING


class ProvisionError(RuntimeError):
    """The key could not be installed (or its installation not proven); one line."""


@dataclass(frozen=True)
class InstallReport:
    """What :func:`install_key` did: where the vehicle was, how many SETUP_SIGNING it sent."""

    system_id: int
    address: Hashable | None
    attempts: int
    fingerprint: str


class _Listener:
    """The transport's receiver: frames of the target system id, kept for the installer."""

    def __init__(self, system_id: int) -> None:
        self.system_id = system_id
        self._extras = crc_extras()
        self._dgram = FrameParser(self._extras)
        self._streams: dict[Hashable, FrameParser] = {}
        self.frames: asyncio.Queue[tuple[Frame, Hashable]] = asyncio.Queue(maxsize=4096)

    def _keep(self, frames: list[Frame], addr: Hashable) -> None:
        for f in frames:
            if f[1] == self.system_id:
                with contextlib.suppress(asyncio.QueueFull):
                    self.frames.put_nowait((f, addr))

    def datagram_received(self, data: bytes, addr: Hashable) -> None:
        self._keep(self._dgram.feed_datagram(data), addr)

    def stream_received(self, data: bytes, addr: Hashable) -> None:
        parser = self._streams.setdefault(addr, FrameParser(self._extras))
        self._keep(parser.feed_stream(data), addr)

    def stream_reset(self, addr: Hashable) -> None:
        parser = self._streams.get(addr)
        if parser is not None:
            parser.reset()


def _setup_signing(
    encoder: Encoder, system_id: int, key: SigningKey, current: SigningState | None
) -> bytes:
    """SETUP_SIGNING for the vehicle's autopilot (not broadcast, as the spec asks)."""
    msg = mavlink.MAVLink_setup_signing_message(
        system_id, mavlink.MAV_COMP_ID_AUTOPILOT1, list(key.secret), timestamp_at(time.time())
    )
    frame = encoder.pack(msg)
    if current is not None:
        frame = current.sign(frame, msg.crc_extra, mcrf4xx)
    return frame


async def install_key(
    uri: str,
    system_id: int,
    key: SigningKey,
    *,
    current: SigningKey | None = None,
    timeout_s: float = 5.0,
    resend_s: float = 0.5,
    gcs_system_id: int = 255,
    gcs_component_id: int = 190,
    transport: Transport | None = None,
) -> InstallReport:
    """Install ``key`` on the vehicle ``system_id`` reached at ``uri`` and prove it (see the
    module docstring). Raises :class:`ProvisionError` (one line) when it cannot, ValueError for a
    bad URI, OSError when the transport cannot be opened."""
    if not 1 <= system_id <= 255:
        raise ValueError(f"system id must be 1..255, got {system_id}")
    endpoint = parse_endpoint(uri)
    transport = transport if transport is not None else make_transport(endpoint)
    listener = _Listener(system_id)
    encoder = Encoder(gcs_system_id, gcs_component_id)
    old = SigningState(current, link_id=PROVISION_LINK_ID) if current is not None else None
    new = SigningState(key)
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout_s
    await transport.open(listener)
    try:
        addr: Hashable | None = None
        attempts = 0
        next_send = loop.time()
        while (now := loop.time()) < deadline:
            can_send = addr is not None or transport.fixed_peer
            if can_send and now >= next_send:
                data = _setup_signing(encoder, system_id, key, old)
                if transport.send(data, addr):
                    attempts += 1
                next_send = now + resend_s
            until = min(deadline, next_send) if can_send else deadline
            try:
                (msgid, sysid, comp, _seq, _payload, raw), src = await asyncio.wait_for(
                    listener.frames.get(), max(0.0, until - loop.time())
                )
            except asyncio.TimeoutError:
                continue
            if msgid == HEARTBEAT and new.verify(raw, msgid, sysid, comp) is None:
                return InstallReport(system_id, src, attempts, key.fingerprint)
            if addr is None and (old is None or old.verify(raw, msgid, sysid, comp) is None):
                addr = src
        if addr is None and not transport.fixed_peer:
            raise ProvisionError(
                f"never heard system {system_id} on {uri} within "
                f"{timeout_s:g} s; is the vehicle sending there?"
            )
        hint = (
            ""
            if current is not None
            else "; if the vehicle already has a key, give it with --current-key"
        )
        raise ProvisionError(
            f"system {system_id}: no heartbeat signed with key {key.fingerprint} within "
            f"{timeout_s:g} s after {attempts} SETUP_SIGNING{hint}"
        )
    finally:
        await transport.close()
