"""Configuration of a MAVLink link: the URI and the options, parsed once into frozen values.

URIs:
    ``udpin://HOST:PORT``    bind HOST:PORT and listen; reply to where each vehicle last sent from.
    ``udpout://HOST:PORT``   send to HOST:PORT from an ephemeral local port.
    ``tcp://HOST:PORT``      TCP client, reconnecting.
    ``serial:///dev/ttyX?baud=57600``  a serial line (needs pyserial).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from urllib.parse import parse_qs, urlsplit

from links.clock import Clock
from links.mavlink.tlog import FrameSink
from links.registry import schemes_of

__all__ = ["SCHEMES", "Endpoint", "MavlinkOptions", "parse_endpoint"]

SCHEMES = schemes_of("links.mavlink")  # udpin, udpout, tcp, serial


@dataclass(frozen=True)
class Endpoint:
    """Where a link connects. ``host``/``port`` for UDP/TCP, ``path``/``baud`` for serial."""

    scheme: str
    host: str = ""
    port: int = 0
    path: str = ""
    baud: int = 57600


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
        query = parse_qs(parts.query)
        unknown = set(query) - {"baud"}
        if unknown:
            raise ValueError(f"{uri!r}: unknown serial option(s) {sorted(unknown)}; known: baud")
        baud_text = query.get("baud", ["57600"])[-1]
        try:
            baud = int(baud_text)
        except ValueError:
            raise ValueError(f"{uri!r}: baud must be an integer, got {baud_text!r}") from None
        if baud <= 0:
            raise ValueError(f"{uri!r}: baud must be positive, got {baud}")
        return Endpoint(scheme, path=path, baud=baud)
    try:
        port = parts.port
    except ValueError:
        raise ValueError(f"{uri!r}: port must be an integer 0..65535") from None
    host = parts.hostname or ""
    if not host or port is None:
        raise ValueError(f"{uri!r}: expected {scheme}://HOST:PORT")
    if port == 0 and scheme != "udpin":
        raise ValueError(f"{uri!r}: port 0 is only meaningful for udpin (bind any free port)")
    return Endpoint(scheme, host=host, port=port)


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

    def __post_init__(self) -> None:
        positive = (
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
