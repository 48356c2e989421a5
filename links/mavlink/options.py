"""Configuration of a MAVLink link: the URI and the options, parsed once into frozen values.

URIs:
    ``udpin://HOST:PORT``    bind HOST:PORT and listen; reply to where each vehicle last sent from.
    ``udpout://HOST:PORT``   send to HOST:PORT from an ephemeral local port.
    ``tcp://HOST:PORT``      TCP client, reconnecting.
    ``serial:///dev/ttyX?baud=57600``  a serial line (needs pyserial).

Every scheme takes ``?signing=KEYFILE``: sign what the link sends and refuse what is not
signed with that key (:mod:`links.mavlink.signing`; several options join with ``&``). A relative
KEYFILE is relative to the current folder (the ``gcs`` commands make a mission's relative key
paths relative to the mission file first); ``~`` is expanded. The path is not secret; the file is.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from urllib.parse import parse_qs, urlsplit

from links.clock import Clock
from links.mavlink.signing import SigningKey, load_key_file
from links.mavlink.tlog import FrameSink
from links.registry import schemes_of

__all__ = ["SCHEMES", "Endpoint", "MavlinkOptions", "parse_endpoint", "with_uri_key"]

SCHEMES = schemes_of("links.mavlink")  # udpin, udpout, tcp, serial


@dataclass(frozen=True)
class Endpoint:
    """Where a link connects. ``host``/``port`` for UDP/TCP, ``path``/``baud`` for serial;
    ``signing``: the key file named by ``?signing=`` (as written, not yet read), or ""."""

    scheme: str
    host: str = ""
    port: int = 0
    path: str = ""
    baud: int = 57600
    signing: str = ""


def _query(uri: str, text: str, known: tuple[str, ...]) -> dict[str, str]:
    """The URI's ``?name=value&...`` options, each at most once, all of them known."""
    query = parse_qs(text, keep_blank_values=True)
    unknown = sorted(set(query) - set(known))
    if unknown:
        raise ValueError(f"{uri!r}: unknown option(s) {unknown}; known: {', '.join(known)}")
    out = {}
    for name, values in query.items():
        if name == "signing" and any(_looks_like_key(v) for v in values):
            # Not echoed: the URI would put the key in the error, the logs and the terminal.
            raise ValueError(
                "?signing= takes a key file, not a key: keep keys out of mission "
                "files (gcs keys create FILE)"
            )
        if len(values) > 1:
            raise ValueError(f"{uri!r}: option {name} given {len(values)} times")
        if not values[0]:
            raise ValueError(f"{uri!r}: option {name} needs a value")
        out[name] = values[0]
    return out


def _looks_like_key(text: str) -> bool:
    """64 hex digits: a signing key written where its file's name belongs."""
    return len(text) == 64 and all(c in "0123456789abcdefABCDEF" for c in text)


def parse_endpoint(uri: str) -> Endpoint:
    """Parse a MAVLink link URI; ValueError says what is wrong with which part."""
    parts = urlsplit(uri)
    scheme = parts.scheme.lower()
    if scheme not in SCHEMES:
        raise ValueError(f"{uri!r}: scheme must be one of {', '.join(SCHEMES)}")
    if scheme == "serial":
        path = (parts.netloc + parts.path) or ""
        if not path:
            raise ValueError(f"{uri!r}: serial URI needs a device path (serial:///dev/ttyUSB0)")
        query = _query(uri, parts.query, ("baud", "signing"))
        baud_text = query.get("baud", "57600")
        try:
            baud = int(baud_text)
        except ValueError:
            raise ValueError(f"{uri!r}: baud must be an integer, got {baud_text!r}") from None
        if baud <= 0:
            raise ValueError(f"{uri!r}: baud must be positive, got {baud}")
        return Endpoint(scheme, path=path, baud=baud, signing=query.get("signing", ""))
    query = _query(uri, parts.query, ("signing",))
    try:
        port = parts.port
    except ValueError:
        raise ValueError(f"{uri!r}: port must be an integer 0..65535") from None
    host = parts.hostname or ""
    if not host or port is None:
        raise ValueError(f"{uri!r}: expected {scheme}://HOST:PORT")
    if port == 0 and scheme != "udpin":
        raise ValueError(f"{uri!r}: port 0 is only meaningful for udpin (bind any free port)")
    return Endpoint(scheme, host=host, port=port, signing=query.get("signing", ""))


@dataclass(frozen=True)
class MavlinkOptions:
    """Options of a MAVLink link (the ``**options`` of the registry factory).

    Attributes:
        loss_timeout_s: a vehicle silent this long is lost (VEHICLE_LOST), s.
        tlog: where every frame in and out is logged (:class:`~links.mavlink.tlog.TlogWriter`).
        control_rate_hz: rate of the set-point keep-alive, Hz (>= 5).
        setpoint_keepalive_s: how long the last set point is re-sent after the caller stopped
            sending, s. Past it the stream stops, so a dead planner trips the autopilot's own
            offboard-loss failsafe.
        offboard_lead_s: zero-velocity streaming before PX4 OFFBOARD is requested, s.
        gcs_system_id, gcs_component_id: our MAVLink identity.
        position_rate_hz: LOCAL_POSITION_NED rate requested from each vehicle, Hz; also the
            expected rate that ``link_quality`` compares against.
        message_rates_hz: further message id -> rate requests, Hz.
        heartbeat_period_s: GCS HEARTBEAT period, s.
        command_timeout_s, command_retries, in_progress_timeout_s: see
            :class:`~links.mavlink.commands.CommandTracker`.
        origins: vehicle id -> (3,) world ENU position (m) of that vehicle's local NED origin.
        clock: the :class:`links.clock.Clock` that stamps receive times and drives every timer
            (heartbeat, keep-alive, link loss, command retries); default
            :class:`links.clock.LoopClock`, the event loop's monotonic time.
        signing_key: sign every frame sent and refuse frames not signed with this key
            (:mod:`links.mavlink.signing`); usually from the URI's ``?signing=KEYFILE``.
        owner_rebind_s: a vehicle's system id stays bound to the address it was first heard
            from; another address may take it over only after the owner has been silent this
            long (and at least ``loss_timeout_s``), s. With signing on, only a source that
            signs validly can ever be heard, so only a key holder can take it over.
    """

    loss_timeout_s: float = 2.0
    tlog: FrameSink | None = None
    control_rate_hz: float = 10.0
    setpoint_keepalive_s: float = 1.0
    offboard_lead_s: float = 0.5
    gcs_system_id: int = 255
    gcs_component_id: int = 190
    position_rate_hz: float = 30.0
    message_rates_hz: Mapping[int, float] = dataclasses.field(default_factory=dict)
    heartbeat_period_s: float = 1.0
    command_timeout_s: float = 0.5
    command_retries: int = 3
    in_progress_timeout_s: float = 30.0
    origins: Mapping[str, Sequence[float]] = dataclasses.field(default_factory=dict)
    clock: Clock | None = None
    signing_key: SigningKey | None = None
    owner_rebind_s: float = 5.0

    def __post_init__(self) -> None:
        positive = (
            "owner_rebind_s",
            "loss_timeout_s",
            "control_rate_hz",
            "setpoint_keepalive_s",
            "position_rate_hz",
            "heartbeat_period_s",
            "command_timeout_s",
            "in_progress_timeout_s",
        )
        for name in positive:
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
                raise ValueError(f"option {name}: expected a positive number, got {value!r}")
        if self.control_rate_hz < 5:
            raise ValueError(
                f"option control_rate_hz: expected >= 5 Hz (autopilots drop offboard control "
                f"below a few Hz), got {self.control_rate_hz!r}"
            )
        if self.offboard_lead_s < 0:
            raise ValueError(f"option offboard_lead_s: expected >= 0, got {self.offboard_lead_s}")
        for name in ("gcs_system_id", "gcs_component_id"):
            value = getattr(self, name)
            if not isinstance(value, int) or not 1 <= value <= 255:
                raise ValueError(f"option {name}: expected an integer 1..255, got {value!r}")
        if not isinstance(self.command_retries, int) or self.command_retries < 0:
            raise ValueError(
                f"option command_retries: expected an integer >= 0, got {self.command_retries!r}"
            )
        for msgid, hz in self.message_rates_hz.items():
            if not isinstance(msgid, int) or not (isinstance(hz, (int, float)) and hz > 0):
                raise ValueError(
                    f"option message_rates_hz: expected msgid -> positive Hz, got {msgid!r}: {hz!r}"
                )
        if self.tlog is not None and not callable(getattr(self.tlog, "write", None)):
            raise ValueError("option tlog: expected a writer with write(frame: bytes)")
        if self.signing_key is not None and not isinstance(self.signing_key, SigningKey):
            raise ValueError(
                "option signing_key: expected a links.mavlink.signing.SigningKey "
                "(or ?signing=KEYFILE on the URI)"
            )
        if self.clock is not None and not (
            callable(getattr(self.clock, "now", None))
            and callable(getattr(self.clock, "sleep_until", None))
        ):
            raise ValueError(
                "option clock: expected a links.clock.Clock (now() and sleep_until(t)), "
                f"got {self.clock!r}"
            )

    @classmethod
    def from_options(cls, options: Mapping[str, object]) -> MavlinkOptions:
        """Build from the registry factory's keyword options; unknown names raise ValueError."""
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(options) - known)
        if unknown:
            raise ValueError(
                f"unknown MAVLink link option(s) {unknown}; known: {', '.join(sorted(known))}"
            )
        return cls(**options)  # type: ignore[arg-type]


def with_uri_key(options: MavlinkOptions, endpoint: Endpoint) -> MavlinkOptions:
    """``options`` with the key the URI names (``?signing=KEYFILE``) read in; the same options
    when the URI names none. ValueError (:class:`~links.mavlink.signing.KeyFileError`, one
    line) for an unusable key file, or a different key already in the options."""
    if not endpoint.signing:
        return options
    key = load_key_file(endpoint.signing)
    if options.signing_key is not None and options.signing_key != key:
        raise ValueError(f"option signing_key and ?signing={endpoint.signing} are different keys")
    return dataclasses.replace(options, signing_key=key)
