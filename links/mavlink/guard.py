"""What a MAVLink link lets in and how it signs what it sends, around its signing state.

:class:`FrameGuard` is the link core's one place for signing. With a key it signs every frame
the core sends; it holds the signing state whose ``verify`` the core calls on every frame it
routes to a vehicle (counted by reason); it says which refusals are worth a link event (the
first of each kind from each address for each system id, at most :data:`MAX_REPORTS`, so a
flood from many ports grows neither memory nor the event stream); and it turns frames into
what the ``.tlog`` may hold: no signature blocks (the spec: logs should not collect signatures)
and never SETUP_SIGNING, which carries a key. Without a key it lets everything through
unchanged, as the link always did."""

from __future__ import annotations

from collections.abc import Hashable, Mapping

from links.mavlink.framing import mcrf4xx
from links.mavlink.signing import (
    BAD_SIGNATURE,
    REPLAYED,
    STALE,
    UNSIGNED,
    SigningState,
    strip_signature,
)

__all__ = ["MAX_REPORTS", "SETUP_SIGNING", "FrameGuard"]

SETUP_SIGNING = 256
MAX_REPORTS = 256

_WHY = {
    "unsigned_refused": "an unsigned frame",
    "bad_signature": "a frame with a wrong signature",
    "replayed": "a replayed frame (timestamp not newer than its stream's)",
    "stale_timestamp": "a frame more than a minute older than the link's time",
}


class FrameGuard:
    """Signing policy of one link.

    Args:
        signing: the link's signing state, or None (signing off).
        crc_extras: message id -> crc_extra (a signed header needs a new CRC).
    """

    def __init__(self, signing: SigningState | None, crc_extras: Mapping[int, int]) -> None:
        self.signing = signing
        self._extras = crc_extras
        # The signing state's own counts: signed_ok, unsigned_allowed and each refusal.
        self.counts: dict[str, int] = signing.counts if signing is not None else {}
        self._reported: set[tuple[int, Hashable, str]] = set()

    @property
    def on(self) -> bool:
        return self.signing is not None

    def outgoing(self, data: bytes) -> bytes:
        """One of our frames as it goes on the wire: signed when signing is on."""
        s = self.signing
        if s is None:
            return data
        return s.sign(data, self._extras[_msgid(data)], mcrf4xx)

    def signed_checked(self) -> int:
        """How many signed frames were checked (whatever the verdict)."""
        c = self.counts
        return (
            c.get("signed_ok", 0) + c.get(BAD_SIGNATURE, 0) + c.get(REPLAYED, 0) + c.get(STALE, 0)
        )

    def first_report(self, sysid: int, addr: Hashable, why: str) -> bool:
        """True the first time (system id, address, reason) is refused, while fewer than
        :data:`MAX_REPORTS` were; the caller then reports it."""
        key = (sysid, addr, why)
        if key in self._reported or len(self._reported) >= MAX_REPORTS:
            return False
        self._reported.add(key)
        return True

    @staticmethod
    def describe(sysid: int, addr: Hashable, why: str) -> str:
        """The event's detail: what came from where, and why it was refused."""
        hint = " (is the vehicle's key installed? gcs keys install)" if why == UNSIGNED else ""
        return (
            f"{_WHY.get(why, why)} claiming system id {sysid} from {addr} refused: "
            f"signing is on{hint}"
        )

    def for_log(self, raw: bytes, msgid: int) -> bytes | None:
        """What the ``.tlog`` gets for a frame: None for SETUP_SIGNING (it carries a key), the
        frame without its signature block when signed, else the frame itself."""
        if msgid == SETUP_SIGNING:
            return None
        if raw[0] != 0xFD or not raw[2] & 1:
            return raw
        extra = self._extras.get(msgid)
        return raw if extra is None else strip_signature(raw, extra, mcrf4xx)


def _msgid(frame: bytes) -> int:
    return frame[7] | (frame[8] << 8) | (frame[9] << 16)
