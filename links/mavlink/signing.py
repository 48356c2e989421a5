"""MAVLink 2 message signing: keys and key files, signatures, and the rules for accepting frames.

What the spec says (https://mavlink.io/en/guide/message_signing.html): a signed MAVLink 2 frame
has incompat flag 0x01 set and 13 bytes appended after its CRC: the link id (1 byte), a 48-bit
little-endian timestamp in 10 us units since 1 January 2015 GMT, and the first 6 bytes of
``SHA-256(secret_key (32) + header + payload + CRC + link id + timestamp)``. Timestamps increase
per *stream*, the tuple (system id, component id, link id).

How a frame is accepted here (:meth:`SigningState.verify`), in this order:

1. **Unsigned** (MAVLink 1, or MAVLink 2 without flag 0x01): refused, except the message ids of
   :data:`UNSIGNED_ALLOWED`: RADIO_STATUS only, the one the spec names ("to make life easier for
   telemetry radios"). The link uses no RADIO_STATUS field, so accepting it unsigned moves
   nothing.
2. **Signature**: compared in constant time; a mismatch is refused *before the timestamp is
   looked at*, and nothing a refused frame carries is recorded. pymavlink 2.4's
   ``check_signature`` records a new stream's timestamp before it checks the signature, so one
   forged frame with a far-future timestamp locks the genuine stream out; not here.
3. **Replay window**: a known stream needs a timestamp greater than its last accepted one
   (an exact replay is refused); a new stream's first timestamp may be at most
   :data:`NEW_STREAM_WINDOW` (1 minute) behind the local timestamp, the largest of the wall
   clock, the newest timestamp accepted and the last one sent. Ahead of it is accepted, as the
   spec says: only a key holder can sign one, and refusing it would lock out a vehicle whose
   clock runs ahead.
4. **Accepted**: the stream's timestamp and the newest timestamp are recorded; frames we send
   afterwards carry a larger timestamp (the spec's "replaced by the incoming timestamp").

Outgoing timestamps (:meth:`SigningState.next_timestamp`) never repeat and never go backwards:
the largest of the previous one + 1, the wall clock and the newest accepted. Derived from the wall
clock, they survive a restart without being stored, as long as the wall clock does not step back
further than the restart took.

Keys (:class:`SigningKey`) never show their secret: ``repr`` and ``str`` give a fingerprint.
Key files (:func:`load_key_file`) must not be readable or writable by group or others.

Standard library only, and no other module of the link: the simulated vehicles check signatures
by these same rules (the one import ``sim`` makes from ``links`` besides the clock; see
``pyproject.toml``).
"""

from __future__ import annotations

import errno
import hashlib
import hmac
import os
import stat
import time
from collections.abc import Callable, Iterable
from pathlib import Path

__all__ = [
    "BAD_SIGNATURE",
    "KEY_LEN",
    "NEW_STREAM_WINDOW",
    "REFUSALS",
    "REPLAYED",
    "STALE",
    "UNSIGNED",
    "UNSIGNED_ALLOWED",
    "KeyFileError",
    "SigningKey",
    "SigningState",
    "load_key_file",
    "sign_frame",
    "strip_signature",
    "timestamp_at",
    "write_key_file",
]

KEY_LEN = 32
MAGIC_V2 = 0xFD
HEADER_V2 = 10
IFLAG_SIGNED = 0x01
SIGNATURE_LEN = 13
EPOCH_2015_S = 1_420_070_400  # 2015-01-01T00:00:00Z in Unix seconds
UNITS_PER_S = 100_000  # timestamp units (10 us) per second
NEW_STREAM_WINDOW = 60 * UNITS_PER_S  # 6,000,000: one minute, the spec's bound
MAX_TIMESTAMP = (1 << 48) - 1
RADIO_STATUS = 109
UNSIGNED_ALLOWED = frozenset({RADIO_STATUS})
MAX_KEY_FILE = 256  # bytes: a key file is 32 raw bytes or 64 hex digits

# Why a frame was refused; also the names the link counts them under.
UNSIGNED = "unsigned_refused"
BAD_SIGNATURE = "bad_signature"
REPLAYED = "replayed"
STALE = "stale_timestamp"
REFUSALS = (UNSIGNED, BAD_SIGNATURE, REPLAYED, STALE)

Crc16 = Callable[[bytes, int], int]  # (data, initial) -> CRC-16/MCRF4XX, e.g. framing.mcrf4xx


class KeyFileError(ValueError):
    """A key file that cannot be used; ``str()`` is one line naming the file."""


def timestamp_at(unix_s: float) -> int:
    """The signing timestamp (10 us units since 2015-01-01 GMT) of a Unix time in seconds."""
    return min(MAX_TIMESTAMP, max(0, int((unix_s - EPOCH_2015_S) * UNITS_PER_S)))


class SigningKey:
    """A 32-byte MAVLink signing secret. ``repr``/``str`` show a fingerprint, never the secret.

    Args:
        secret: 32 bytes, not all zero (an all-zero key means "signing off" in SETUP_SIGNING).
        source: where it came from (a file name), for messages.
    """

    __slots__ = ("_secret", "source")

    def __init__(self, secret: bytes, source: str = "") -> None:
        if not isinstance(secret, (bytes, bytearray)) or len(secret) != KEY_LEN:
            raise ValueError(f"a signing key is {KEY_LEN} bytes")
        if not any(secret):
            raise ValueError("a signing key of all zeros means 'signing off'; make a real one")
        self._secret = bytes(secret)
        self.source = source

    @classmethod
    def generate(cls, source: str = "") -> SigningKey:
        """32 bytes from the OS's cryptographic random source."""
        return cls(os.urandom(KEY_LEN), source)

    @property
    def secret(self) -> bytes:
        """The raw secret: for hashing and SETUP_SIGNING only; never log it."""
        return self._secret

    @property
    def fingerprint(self) -> str:
        """16 hex digits of SHA-256 of the secret: tells keys apart, reveals nothing usable."""
        return hashlib.sha256(b"mavlink-signing-key:" + self._secret).hexdigest()[:16]

    def __repr__(self) -> str:
        where = f", source={self.source!r}" if self.source else ""
        return f"SigningKey(fingerprint={self.fingerprint!r}{where})"

    __str__ = __repr__

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, SigningKey):
            return NotImplemented
        return hmac.compare_digest(self._secret, other._secret)

    def __hash__(self) -> int:
        return hash(self.fingerprint)

    def __reduce__(self) -> object:
        # Pickling would put the secret in whatever the pickle is written to (a process pool's
        # pipe, a cache file): pass the key file's name instead.
        raise TypeError("a SigningKey is not pickled; pass its key file instead")


def _parse_key(data: bytes, name: str) -> bytes:
    if len(data) == KEY_LEN:
        return data
    text = data.strip()
    if len(text) == 2 * KEY_LEN:
        try:
            return bytes.fromhex(text.decode("ascii"))
        except (UnicodeDecodeError, ValueError):
            pass
    raise KeyFileError(
        f"{name}: expected {KEY_LEN} raw bytes or {2 * KEY_LEN} hex digits "
        f"(gcs keys create makes one)"
    )


def load_key_file(path: str | os.PathLike[str]) -> SigningKey:
    """Read a key file (``~`` expanded); :class:`KeyFileError` (one line) if it is missing,
    not a regular file, readable or writable by group or others, or not a key."""
    p = Path(path).expanduser()
    try:
        fd = os.open(p, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
    except FileNotFoundError:
        raise KeyFileError(f"{p}: no such key file (gcs keys create {p} makes one)") from None
    except OSError as exc:
        raise KeyFileError(f"{p}: cannot open the key file ({exc.strerror})") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise KeyFileError(f"{p}: not a regular file")
        mode = stat.S_IMODE(st.st_mode)
        if mode & 0o077:
            raise KeyFileError(
                f"{p}: key file has mode {mode:04o}, open to group or others; chmod 600 {p}"
            )
        data = os.read(fd, MAX_KEY_FILE + 1)
    except OSError as exc:
        raise KeyFileError(f"{p}: cannot read the key file ({exc.strerror})") from None
    finally:
        os.close(fd)
    if len(data) > MAX_KEY_FILE:
        raise KeyFileError(f"{p}: too large for a key file")
    secret = _parse_key(data, str(p))
    try:
        return SigningKey(secret, str(p))
    except ValueError as exc:
        raise KeyFileError(f"{p}: {exc}") from None


def write_key_file(path: str | os.PathLike[str], key: SigningKey, *, force: bool = False) -> Path:
    """Write ``key`` as 64 hex digits to ``path`` (``~`` expanded), mode 0600. An existing file
    is replaced only with ``force`` (atomically); :class:`KeyFileError` (one line) otherwise."""
    p = Path(path).expanduser()
    text = (key.secret.hex() + "\n").encode("ascii")
    if p.is_dir():
        raise KeyFileError(f"{p}: is a folder")
    target = p
    if force:
        target = p.with_name(f".{p.name}.{os.getpid()}.tmp")
    try:
        fd = os.open(target, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except FileExistsError:
        raise KeyFileError(f"{p}: exists; not replaced (--force replaces it)") from None
    except OSError as exc:
        raise KeyFileError(f"{p}: cannot create the key file ({exc.strerror})") from None
    try:
        os.fchmod(fd, 0o600)  # whatever the umask
        os.write(fd, text)
        os.fsync(fd)
    except OSError as exc:
        os.close(fd)
        target.unlink(missing_ok=True)
        raise KeyFileError(f"{p}: cannot write the key file ({exc.strerror})") from None
    os.close(fd)
    if force:
        try:
            os.replace(target, p)
        except OSError as exc:
            target.unlink(missing_ok=True)
            reason = exc.strerror or errno.errorcode.get(exc.errno or 0, "error")
            raise KeyFileError(f"{p}: cannot replace the key file ({reason})") from None
    return p


_sha256 = hashlib.sha256  # bound once: verify() is on the ingest's hot path
_compare = hmac.compare_digest  # constant time: a signature is not guessed byte by byte
_from_bytes = int.from_bytes


def _sha48(secret: bytes, signed_part: bytes) -> bytes:
    return _sha256(secret + signed_part).digest()[:6]


def sign_frame(
    frame: bytes, secret: bytes, link_id: int, timestamp: int, crc_extra: int, crc16: Crc16
) -> bytes:
    """An unsigned MAVLink 2 frame, signed: flag 0x01 set, the CRC recomputed over the new
    header (it covers the flags), then link id, timestamp and signature appended."""
    if len(frame) < HEADER_V2 + 2 or frame[0] != MAGIC_V2 or frame[2] & IFLAG_SIGNED:
        raise ValueError("sign_frame: expected an unsigned MAVLink 2 frame")
    end = HEADER_V2 + frame[1]
    body = bytearray(frame[:end])
    body[2] |= IFLAG_SIGNED
    crc = crc16(bytes((crc_extra,)), crc16(bytes(body[1:]), 0xFFFF))
    body += crc.to_bytes(2, "little")
    body.append(link_id & 0xFF)
    body += timestamp.to_bytes(6, "little")
    return bytes(body) + _sha48(secret, bytes(body))


def strip_signature(frame: bytes, crc_extra: int, crc16: Crc16) -> bytes:
    """A signed MAVLink 2 frame without its signature (flag cleared, CRC recomputed), for logs:
    the spec asks that logs not collect signatures. Other frames are returned as they are."""
    if (
        len(frame) < HEADER_V2 + 2 + SIGNATURE_LEN
        or frame[0] != MAGIC_V2
        or not (frame[2] & IFLAG_SIGNED)
    ):
        return frame
    end = HEADER_V2 + frame[1]
    body = bytearray(frame[:end])
    body[2] &= ~IFLAG_SIGNED & 0xFF
    crc = crc16(bytes((crc_extra,)), crc16(bytes(body[1:]), 0xFFFF))
    return bytes(body) + crc.to_bytes(2, "little")


class SigningState:
    """One endpoint's signing: the key, the replay window per stream, outgoing timestamps.

    Args:
        key: the shared secret.
        link_id: the link id our own frames carry (the spec's channel number).
        wall_clock: Unix time in seconds (injected by tests).
        window: how far (timestamp units) a new stream's first timestamp may lag the local one.
        unsigned_allowed: message ids accepted unsigned (default :data:`UNSIGNED_ALLOWED`).
        timestamp: a local timestamp to start from (SETUP_SIGNING's ``initial_timestamp``).

    The stream table grows only with frames that carry a valid signature, so only key holders
    can make it grow.
    """

    def __init__(
        self,
        key: SigningKey,
        *,
        link_id: int = 0,
        wall_clock: Callable[[], float] = time.time,
        window: int = NEW_STREAM_WINDOW,
        unsigned_allowed: Iterable[int] = UNSIGNED_ALLOWED,
        timestamp: int = 0,
    ) -> None:
        if not 0 <= link_id <= 255:
            raise ValueError(f"link id must be 0..255, got {link_id}")
        self.key = key
        self.link_id = link_id
        self._secret = key.secret
        self._wall = wall_clock
        self._window = window
        self._allowed = frozenset(unsigned_allowed)
        self._streams: dict[int, int] = {}  # (sysid << 16 | compid << 8 | link id) -> last
        # What verify() let in and kept out, by reason (the link reports these counts).
        self.counts: dict[str, int] = dict.fromkeys(("signed_ok", "unsigned_allowed", *REFUSALS), 0)
        self._newest = min(max(0, int(timestamp)), MAX_TIMESTAMP)  # newest known to us
        self._last_sent = 0

    def __repr__(self) -> str:
        n = len(self._streams)
        return f"SigningState(key={self.key!r}, link_id={self.link_id}, streams={n})"

    @property
    def streams(self) -> int:
        """How many (system, component, link id) streams have been accepted."""
        return len(self._streams)

    def local_timestamp(self) -> int:
        """The largest of the wall clock, the newest accepted timestamp and the last one sent."""
        now = timestamp_at(self._wall())
        return max(now, self._newest, self._last_sent)

    def verify(self, frame: bytes, msgid: int, sysid: int, compid: int) -> str | None:
        """None if ``frame`` (a whole CRC-valid frame, signature included) is accepted, else
        why not (:data:`UNSIGNED`, :data:`BAD_SIGNATURE`, :data:`REPLAYED`, :data:`STALE`),
        counted in :attr:`counts` either way. Only an accepted frame changes any other state."""
        counts = self.counts
        if frame[0] != MAGIC_V2 or not frame[2] & IFLAG_SIGNED:
            if msgid in self._allowed:
                counts["unsigned_allowed"] += 1
                return None
            counts[UNSIGNED] += 1
            return UNSIGNED
        if not _compare(_sha256(self._secret + frame[:-6]).digest()[:6], frame[-6:]):
            counts[BAD_SIGNATURE] += 1
            return BAD_SIGNATURE
        # The signature holds: only now is anything the frame says believed.
        ts = _from_bytes(frame[-12:-6], "little")
        stream = (sysid << 16) | (compid << 8) | frame[-13]  # (system, component, link id)
        streams = self._streams
        last = streams.get(stream)
        if last is None:
            if ts + self._window < self.local_timestamp():
                counts[STALE] += 1
                return STALE
        elif ts <= last:
            counts[REPLAYED] += 1
            return REPLAYED
        streams[stream] = ts
        if ts > self._newest:
            self._newest = ts
        counts["signed_ok"] += 1
        return None

    def next_timestamp(self) -> int:
        """The timestamp of our next frame: > the previous one, >= wall clock and newest seen."""
        ts = max(self._last_sent + 1, self.local_timestamp())
        self._last_sent = ts
        return ts

    def sign(self, frame: bytes, crc_extra: int, crc16: Crc16) -> bytes:
        """Sign one of our unsigned MAVLink 2 frames with the next timestamp."""
        return sign_frame(
            frame, self._secret, self.link_id, self.next_timestamp(), crc_extra, crc16
        )
