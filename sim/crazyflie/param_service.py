"""The parameter port (2) of a Crazyflie: TOC, read, write, misc commands. Pure protocol.

Channel 0 (TOC): as the log TOC, info v2 is ``[3, count16, crc32]``, info v1 ``[1, count8, crc32]``.
Channel 1 (read):  v2 ``[id16]`` -> ``[id16, 0, value]`` (``[id16, ENOENT]`` if unknown);
                   v1 ``[id8]``  -> ``[id8, value]``.
Channel 2 (write): v2 ``[id16, value]`` -> ``[id16, value as stored]``; v1 with ``id8``.
                   Writes to read-only parameters are ignored (the reply carries the old value:
                   cflib's param thread blocks until it gets a reply).
Channel 3 (misc):  ``[0, group NUL name NUL, type, value]`` set by name -> ``[1, id16, value]``
                   (value updated) and ``[0, group NUL name NUL, errno]``;
                   ``[2|7, id16]`` extended type -> ``[2, id16, 0]`` / ``[7, id16, 0, 0]``;
                   ``[6|8, id16]`` default value -> ``[6, id16, value]`` / ``[8, id16, 0, value]``;
                   ``[3|4|5, id16]`` persistent store/get/clear -> ``[cmd, id16, ENOENT]``.
"""

from __future__ import annotations

import struct
from collections.abc import Callable

from sim.crazyflie.crtp import Port, build
from sim.crazyflie.toc import Toc, TocEntry, pack_value, unpack_value

__all__ = ["ParamService"]

ENOENT = 2
WriteHook = Callable[[TocEntry, float], float]  # (entry, requested) -> value to store

MISC_SET_BY_NAME, MISC_VALUE_UPDATED, MISC_GET_EXT, MISC_GET_DEFAULT = 0, 1, 2, 6
MISC_GET_EXT_V2, MISC_GET_DEFAULT_V2 = 7, 8
MISC_PERSISTENT = (3, 4, 5)


class ParamService:
    """Parameter values of one vehicle. ``on_write`` may adjust or act on a written value."""

    def __init__(self, toc: Toc, on_write: WriteHook | None = None) -> None:
        self.toc = toc
        self.values = [e.default for e in toc.entries]
        self._on_write = on_write
        self.rejected = 0

    def get(self, full_name: str) -> float:
        entry = self.toc.by_name(full_name)
        if entry is None:
            raise KeyError(full_name)
        return self.values[entry.ident]

    def set(self, full_name: str, value: float) -> None:
        """Set from the vehicle's side (no write hook)."""
        entry = self.toc.by_name(full_name)
        if entry is None:
            raise KeyError(full_name)
        self._store(entry, value)

    def _store(self, entry: TocEntry, value: float) -> None:
        # Round-trip through the C type so a read returns exactly what the vehicle holds.
        self.values[entry.ident] = unpack_value(entry.ctype, pack_value(entry.ctype, value))

    def _value_bytes(self, entry: TocEntry) -> bytes:
        return pack_value(entry.ctype, self.values[entry.ident])

    def _write(self, entry: TocEntry, raw: bytes) -> None:
        if entry.read_only or len(raw) < entry.ctype.size:
            self.rejected += 1
            return
        requested = unpack_value(entry.ctype, raw)
        if self._on_write is not None:
            requested = self._on_write(entry, requested)
        self._store(entry, requested)

    def handle(self, channel: int, payload: bytes) -> list[bytes]:
        if not payload:
            self.rejected += 1
            return []
        if channel == 0:
            return self._toc_request(payload)
        if channel == 1:
            return self._read(payload)
        if channel == 2:
            return self._write_request(payload)
        return self._misc(payload)

    def _reply(self, channel: int, body: bytes) -> list[bytes]:
        return [build(Port.PARAM, channel, body)]

    def _toc_request(self, p: bytes) -> list[bytes]:
        cmd, n = p[0], len(self.toc)
        if cmd == 1:
            return self._reply(0, struct.pack("<BBI", cmd, min(n, 255), self.toc.crc))
        if cmd == 3:
            return self._reply(0, struct.pack("<BHI", cmd, n, self.toc.crc))
        if cmd == 0 and len(p) >= 2 and (e := self.toc.by_id(p[1])) is not None:
            return self._reply(0, bytes((cmd, p[1])) + self.toc.item(e))
        if cmd == 2 and len(p) >= 3 and (e := self.toc.by_id(p[1] | p[2] << 8)) is not None:
            return self._reply(0, bytes(p[:3]) + self.toc.item(e))
        self.rejected += 1
        return []

    def _read(self, p: bytes) -> list[bytes]:
        if len(p) == 1:  # v1
            e = self.toc.by_id(p[0])
            if e is None:
                self.rejected += 1
                return []
            return self._reply(1, bytes(p[:1]) + self._value_bytes(e))
        e = self.toc.by_id(p[0] | p[1] << 8)
        if e is None:
            self.rejected += 1
            return self._reply(1, bytes((p[0], p[1], ENOENT)))
        return self._reply(1, bytes((p[0], p[1], 0)) + self._value_bytes(e))

    def _write_request(self, p: bytes) -> list[bytes]:
        # v2 uses a 16-bit id; with this small TOC a v1 write (8-bit id) is told apart by length.
        for id_len in (2, 1):
            if len(p) <= id_len:
                continue
            ident = p[0] | (p[1] << 8 if id_len == 2 else 0)
            e = self.toc.by_id(ident)
            if e is not None and len(p) - id_len == e.ctype.size:
                self._write(e, p[id_len:])
                return self._reply(2, bytes(p[:id_len]) + self._value_bytes(e))
        self.rejected += 1
        return []

    def _misc(self, p: bytes) -> list[bytes]:
        cmd = p[0]
        if cmd == MISC_SET_BY_NAME:
            return self._set_by_name(p)
        if len(p) < 3:
            self.rejected += 1
            return []
        idb = bytes(p[1:3])
        e = self.toc.by_id(p[1] | p[2] << 8)
        if e is None:
            self.rejected += 1
            return self._reply(3, bytes((cmd,)) + idb + bytes((ENOENT,)))
        if cmd == MISC_GET_EXT:
            return self._reply(3, bytes((cmd,)) + idb + b"\0")
        if cmd == MISC_GET_EXT_V2:
            return self._reply(3, bytes((cmd,)) + idb + b"\0\0")
        if cmd == MISC_GET_DEFAULT:
            return self._reply(3, bytes((cmd,)) + idb + pack_value(e.ctype, e.default))
        if cmd == MISC_GET_DEFAULT_V2:
            return self._reply(3, bytes((cmd,)) + idb + b"\0" + pack_value(e.ctype, e.default))
        if cmd in MISC_PERSISTENT:
            return self._reply(3, bytes((cmd,)) + idb + bytes((ENOENT,)))
        self.rejected += 1
        return []

    def _set_by_name(self, p: bytes) -> list[bytes]:
        parts = p[1:].split(b"\0", 2)
        if len(parts) < 3 or len(parts[2]) < 1:
            self.rejected += 1
            return []
        names = parts[0] + b"\0" + parts[1] + b"\0"
        try:
            full = f"{parts[0].decode('ascii')}.{parts[1].decode('ascii')}"
        except UnicodeDecodeError:
            self.rejected += 1
            return []
        e = self.toc.by_name(full)
        if e is None or e.read_only:
            self.rejected += 1
            return self._reply(3, bytes((MISC_SET_BY_NAME,)) + names + bytes((ENOENT,)))
        self._write(e, parts[2][1:])
        updated = struct.pack("<BH", MISC_VALUE_UPDATED, e.ident) + self._value_bytes(e)
        ack = bytes((MISC_SET_BY_NAME,)) + names + b"\0"
        return self._reply(3, updated) + self._reply(3, ack)
