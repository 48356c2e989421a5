"""MAVLink framing: find frames in bytes, check their CRC, count and drop everything else.

This is the receive half of the codec, written for our own transports instead of pymavlink's
``parse_buffer``. How pymavlink 2.4.50 reports trouble, for comparison: with
``robust_parsing=True`` a junk prefix comes back as ``MAVLink_bad_data`` ("Bad prefix"), and a
CRC failure as ``MAVLink_bad_data`` whose reason starts "invalid MAVLink CRC" (without robust
parsing both raise ``MAVError``); an unknown message id comes back as ``MAVLink_unknown`` with
no CRC check at all; after a CRC failure it resumes *after* the whole claimed frame, skipping
any genuine frame inside it. Three things this parser does differently, on purpose:

* **No state leaks between datagrams.** pymavlink keeps a half-read frame in its buffer, so a
  garbage prefix claiming a long length swallows the start of the *next* datagram. A UDP datagram
  here is parsed on its own (:meth:`FrameParser.feed_datagram`); only stream transports (TCP,
  serial) carry a tail over (:meth:`FrameParser.feed_stream`).
* **Resync after a failed candidate.** When a frame candidate fails (bad CRC, truncated, bad
  flags) the scan restarts one byte after its start marker, as the C library's parser does,
  so a genuine frame following junk in the same buffer is still found.
* **Cheap CRC.** The CRC (CRC-16/MCRF4XX with the message's ``crc_extra``, from pymavlink's
  generated tables) runs in C (``fastcrc``, a pymavlink dependency, or ``binascii`` as fallback).
  Payloads are not decoded here; the caller decodes only the messages it uses.

Counting (:class:`ParseCounters`): each maximal run of rejected bytes between accepted frames
counts once, as ``bad_crc`` if some candidate in it failed its CRC, else as ``bad_frames``.
A frame with an unknown message id cannot be checked; it is skipped whole (counted in
``bad_frames`` and ``unknown_msgid``) when it ends exactly at a frame boundary, else its bytes
are treated as junk.

Signed frames (MAVLink 2 incompat flag 0x01) are passed on with their signature block (the raw
frame keeps it) and *unchecked* here: the CRC does not cover the signature, so checking it is the
link core's job when it has a key (:mod:`links.mavlink.signing`). ``signed_unverified`` counts the
signed frames passed on.
"""

from __future__ import annotations

import binascii
from collections.abc import Callable, Mapping
from dataclasses import dataclass

__all__ = ["Frame", "FrameParser", "ParseCounters", "mcrf4xx"]

MAGIC_V2 = 0xFD
MAGIC_V1 = 0xFE
HEADER_V2 = 10
HEADER_V1 = 6
SIGNATURE_LEN = 13
IFLAG_SIGNED = 0x01
MAX_FRAME = HEADER_V2 + 255 + 2 + SIGNATURE_LEN  # 280 bytes

_REV8 = bytes(int(f"{i:08b}"[::-1], 2) for i in range(256))


def _mcrf4xx_binascii(data: bytes, crc: int = 0xFFFF) -> int:
    """CRC-16/MCRF4XX (MAVLink's X.25 CRC) via ``binascii.crc_hqx``.

    crc_hqx is the non-reflected CCITT CRC; MCRF4XX is its reflected twin, so reflect the input
    bytes and the 16-bit register on the way in and out.
    """
    rev_in = (_REV8[crc & 0xFF] << 8) | _REV8[crc >> 8]
    out = binascii.crc_hqx(data.translate(_REV8), rev_in)
    return (_REV8[out & 0xFF] << 8) | _REV8[out >> 8]


def _pick_crc() -> Callable[[bytes, int], int]:
    try:
        # Imported here: an optional accelerator (pymavlink's own), with a fallback below.
        import fastcrc
    except ImportError:  # pragma: no cover - fastcrc ships with pymavlink >= 2.4.41
        return _mcrf4xx_binascii
    return fastcrc.crc16.mcrf4xx


mcrf4xx = _pick_crc()

# One accepted frame: (msgid, sysid, compid, seq, payload, raw frame bytes).
Frame = tuple[int, int, int, int, bytes, bytes]


@dataclass
class ParseCounters:
    """What the parser rejected or could not check (cumulative)."""

    frames: int = 0
    bad_crc: int = 0
    bad_frames: int = 0
    junk_bytes: int = 0
    truncated: int = 0
    unknown_msgid: int = 0
    bad_flags: int = 0
    signed_unverified: int = 0


class FrameParser:
    """Splits bytes into CRC-checked MAVLink 1/2 frames.

    Args:
        crc_extras: message id -> crc_extra byte (pymavlink's generated ``crc_extra``); frames of
            other ids are unknown and cannot be CRC-checked.
        counters: where rejections are counted (shared with the owner, e.g. a link).
    """

    def __init__(self, crc_extras: Mapping[int, int], counters: ParseCounters | None = None):
        self._extra = {msgid: bytes((int(c) & 0xFF,)) for msgid, c in crc_extras.items()}
        self.counters = counters if counters is not None else ParseCounters()
        self._tail = b""
        # Rejected-span state, carried across stream reads only.
        self._span_open = False
        self._span_crc = False

    def feed_datagram(self, data: bytes) -> list[Frame]:
        """Frames in one datagram; whatever does not form a whole valid frame is dropped."""
        self._span_open = False
        self._span_crc = False
        frames, _ = self._scan(data, final=True)
        return frames

    def feed_stream(self, data: bytes) -> list[Frame]:
        """Frames in the next chunk of a byte stream; an incomplete trailing frame is kept."""
        buf = self._tail + data if self._tail else data
        frames, used = self._scan(buf, final=False)
        self._tail = buf[used:]
        return frames

    def reset(self) -> None:
        """Forget any partial frame (a stream reconnected)."""
        self._tail = b""
        self._close_span()

    def _close_span(self) -> None:
        if self._span_open:
            if self._span_crc:
                self.counters.bad_crc += 1
            else:
                self.counters.bad_frames += 1
        self._span_open = False
        self._span_crc = False

    def _scan(self, data: bytes, final: bool) -> tuple[list[Frame], int]:
        """Scan ``data``; returns the frames and how many bytes were used up (streams keep the
        rest). In ``final`` mode everything is used and an open rejected span is counted."""
        c = self.counters
        extras = self._extra
        crc16 = mcrf4xx
        frames: list[Frame] = []
        n = len(data)
        i = 0
        while i < n:
            b = data[i]
            if b == MAGIC_V2:
                if n - i < HEADER_V2 + 2:
                    if not final:
                        break
                    c.truncated += 1
                    self._span_open = True
                    i += 1
                    continue
                plen = data[i + 1]
                flags = data[i + 2]
                if flags & ~IFLAG_SIGNED:
                    c.bad_flags += 1
                    self._span_open = True
                    i += 1
                    continue
                hl = HEADER_V2
                crc_at = i + HEADER_V2 + plen
                end = crc_at + 2 + (SIGNATURE_LEN if flags else 0)
                msgid = data[i + 7] | (data[i + 8] << 8) | (data[i + 9] << 16)
            elif b == MAGIC_V1:
                if n - i < HEADER_V1 + 2:
                    if not final:
                        break
                    c.truncated += 1
                    self._span_open = True
                    i += 1
                    continue
                plen = data[i + 1]
                flags = 0
                hl = HEADER_V1
                crc_at = i + HEADER_V1 + plen
                end = crc_at + 2
                msgid = data[i + 5]
            else:
                j = _next_magic(data, i + 1, n)
                c.junk_bytes += j - i
                self._span_open = True
                i = j
                continue
            if end > n:
                if not final:
                    break
                c.truncated += 1
                self._span_open = True
                i += 1
                continue
            extra = extras.get(msgid)
            if extra is None:
                if end == n or data[end] == MAGIC_V2 or data[end] == MAGIC_V1:
                    c.unknown_msgid += 1
                    self._close_span()
                    c.bad_frames += 1
                    i = end
                else:
                    c.unknown_msgid += 1
                    self._span_open = True
                    i += 1
                continue
            crc = crc16(extra, crc16(data[i + 1 : crc_at], 0xFFFF))
            if crc != data[crc_at] | (data[crc_at + 1] << 8):
                self._span_open = True
                self._span_crc = True
                i += 1
                continue
            if self._span_open:
                self._close_span()
            if flags:
                c.signed_unverified += 1
            c.frames += 1
            if hl == HEADER_V2:
                frames.append(
                    (
                        msgid,
                        data[i + 5],
                        data[i + 6],
                        data[i + 4],
                        data[i + hl : crc_at],
                        data[i:end],
                    )
                )
            else:
                frames.append(
                    (
                        msgid,
                        data[i + 3],
                        data[i + 4],
                        data[i + 2],
                        data[i + hl : crc_at],
                        data[i:end],
                    )
                )
            i = end
        if final:
            self._close_span()
            return frames, n
        return frames, i


def _next_magic(data: bytes, start: int, n: int) -> int:
    """Index of the next start marker at or after ``start``, or ``n``."""
    a = data.find(b"\xfd", start)
    b = data.find(b"\xfe", start)
    if a < 0:
        return n if b < 0 else b
    if b < 0:
        return a
    return a if a < b else b
