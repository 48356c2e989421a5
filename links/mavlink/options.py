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
from links.mavlink.worldframe import WorldFrame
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
    if "origin" in unknown:
        # Several vehicles may share one URI, so an origin belongs to each vehicle's entry.
        raise ValueError(
            f"{uri!r}: ?origin= is not a link option; give each vehicle's local origin in the "
            "mission as vehicles[].origin: [x, y, z] (world ENU m), or the arena's geodetic "
            "datum as arena.datum: {lat, lon, alt}"
        )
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
        trim_streams: ask each vehicle to stop every stream the link has no use for (the first
            message of an id the link does not decode, nor asked for, is answered with
            MAV_CMD_SET_MESSAGE_INTERVAL -1, once per vehicle and handshake), and to send
            GLOBAL_POSITION_INT, of which only the home altitude is read, at 1 Hz (unless
            ``message_rates_hz`` names it). For large shards: a PX4-like vehicle streams
            ATTITUDE, GPS_RAW_INT... that the link would parse and drop. Off by default: other
            tools on the same MAVLink channel (a tlog reader) may want them.
        heartbeat_period_s: GCS HEARTBEAT period, s.
        command_timeout_s, command_retries, in_progress_timeout_s: see
            :class:`~links.mavlink.commands.CommandTracker`.
        origins: vehicle id -> (3,) world ENU position (m) of that vehicle's local NED origin
            (fixed origins; with ``world`` they are fixed in it).
        world: the :class:`~links.mavlink.worldframe.WorldFrame` shared by every MAVLink link
            of the process, which places each vehicle's local origin in the world (a vehicle's
            position is None until it is placed). None: each link's vehicles have their origin
            at ``origins[id]`` or world (0, 0, 0) at once (right only for one vehicle, or
            vehicles that share one origin).
        clock: the :class:`links.clock.Clock` that stamps receive times and drives every timer
            (heartbeat, keep-alive, link loss, command retries); default
            :class:`links.clock.LoopClock`, the event loop's monotonic time.
        signing_key: sign every frame sent and refuse frames not signed with this key
            (:mod:`links.mavlink.signing`); usually from the URI's ``?signing=KEYFILE``.
        owner_rebind_s: a vehicle's system id stays bound to the address it was first heard
            from; another address may take it over only after the owner has been silent this
            long (and at least ``loss_timeout_s``), s. With signing on, only a source that
            signs validly can ever be heard, so only a key holder can take it over.
        stream_timeout_s, stream_retries: a requested stream that has not started this long
            after its request was answered is requested again, the wait doubling (up to 8x),
            at most ``stream_retries`` times (:mod:`links.mavlink.streams`), s.
        statustext_grace_s: how long a refused command waits for the autopilot's STATUSTEXT
            saying why, when none came before the refusal (:mod:`links.mavlink.refusals`), s.
        prearm_timeout_s: arming waits up to this long for SYS_STATUS's pre-arm check to pass
            (when the autopilot reports one), s; then it tries anyway. Keep it well below the
            bus bridge's 30 s command timeout.
        arm_attempts, arm_retry_s: a refused arm is tried again, ``arm_retry_s`` apart, up to
            ``arm_attempts`` attempts in all.
        param_settle_s: after a parameter set that a command depends on (PX4's MIS_TAKEOFF_ALT
            before a take-off), how long to wait for the autopilot's modules to see it, and
            after that command before the old value is restored, s (>= 0).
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
    trim_streams: bool = False
    heartbeat_period_s: float = 1.0
    command_timeout_s: float = 0.5
    command_retries: int = 3
    in_progress_timeout_s: float = 30.0
    origins: Mapping[str, Sequence[float]] = dataclasses.field(default_factory=dict)
    world: WorldFrame | None = None
    clock: Clock | None = None
    signing_key: SigningKey | None = None
    owner_rebind_s: float = 5.0
    stream_timeout_s: float = 3.0
    stream_retries: int = 4
    statustext_grace_s: float = 0.5
    prearm_timeout_s: float = 15.0
    arm_attempts: int = 3
    arm_retry_s: float = 1.0
    param_settle_s: float = 0.5

    def __post_init__(self) -> None:
        positive = (
            "stream_timeout_s",
            "statustext_grace_s",
            "prearm_timeout_s",
            "arm_retry_s",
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
        for name in ("offboard_lead_s", "param_settle_s"):
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or not math.isfinite(value) or value < 0:
                raise ValueError(f"option {name}: expected a number >= 0, got {value!r}")
        if not isinstance(self.trim_streams, bool):
            raise ValueError(f"option trim_streams: expected true or false, got "
                             f"{self.trim_streams!r}")
        for name in ("gcs_system_id", "gcs_component_id"):
            value = getattr(self, name)
            if not isinstance(value, int) or not 1 <= value <= 255:
                raise ValueError(f"option {name}: expected an integer 1..255, got {value!r}")
        for name, least in (("command_retries", 0), ("stream_retries", 0), ("arm_attempts", 1)):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < least:
                raise ValueError(f"option {name}: expected an integer >= {least}, got {value!r}")
        for msgid, hz in self.message_rates_hz.items():
            if not isinstance(msgid, int) or not (isinstance(hz, (int, float)) and hz > 0):
                raise ValueError(
                    f"option message_rates_hz: expected msgid -> positive Hz, got {msgid!r}: {hz!r}"
                )
        if self.world is not None and not isinstance(self.world, WorldFrame):
            raise ValueError(
                f"option world: expected a links.mavlink.worldframe.WorldFrame, got {self.world!r}"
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
