"""Opening a zenoh session from the service's options, and the QoS each kind of message uses.

Three ways to reach the bus (the CLI maps ``--zenoh-config``, ``--connect``, ``--listen`` here):

(a) nothing given: the embedded default, an in-process peer with multicast scouting off and no
    listen or connect endpoint; every component of one process shares the session;
(b) ``config_file``: a zenoh JSON5 configuration file, used as written (TLS, users, ACL, mode);
(c) ``connect`` / ``listen`` endpoints (``tcp/HOST:7447``, ``tls/HOST:7447``), added to those of the
    file if there is one.

On the command line (:mod:`gcs.cli.commands.live`), ``gcs start`` without any of these listens on
:data:`LOCAL_ENDPOINT` (loopback only) and the other commands connect to it, so that local tools
find a running mission with no flags and nothing is reachable from another host unless asked.

Multicast scouting is always off unless the configuration file sets
``scouting/multicast/enabled`` itself: a swarm bus should not join whatever zenoh network happens
to share the LAN.
"""

from __future__ import annotations

import asyncio
import json
import logging
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import zenoh

__all__ = [
    "DEFAULT_PORT",
    "LOCAL_ENDPOINT",
    "QOS_COMMAND",
    "QOS_SETPOINT",
    "QOS_TELEMETRY",
    "BusConfigError",
    "EndpointInUse",
    "Qos",
    "SessionOptions",
    "Undeclarable",
    "build_config",
    "endpoints_arg",
    "listen_locators",
    "on_zenoh_thread",
    "open_session",
    "open_session_async",
    "undeclare",
]

log = logging.getLogger(__name__)

_MODES = ("peer", "client", "router")

DEFAULT_PORT = 7447  # zenoh's own default port
# Where `gcs start` listens and the other commands connect when given no bus option: loopback,
# so that nothing outside this host reaches the bus unless `--listen` says so.
LOCAL_ENDPOINT = f"tcp/127.0.0.1:{DEFAULT_PORT}"


class BusConfigError(ValueError):
    """The bus configuration could not be built; the message names the file or option."""


class EndpointInUse(BusConfigError):
    """A listen endpoint is taken (another process is bound to the port). ``endpoint`` names it."""

    def __init__(self, endpoint: str) -> None:
        super().__init__(f"{endpoint} is already in use (another gcs start?)")
        self.endpoint = endpoint


# How the transports word a port that is taken (Linux, macOS, Windows).
_IN_USE = (
    "address already in use",
    "address in use",
    "os error 98",
    "os error 48",
    "os error 10048",
)


@dataclass(frozen=True)
class SessionOptions:
    """How to open the bus session. Parsed once at the edge (CLI or mission file).

    Attributes:
        config_file: a zenoh JSON5 configuration file, or None.
        connect: endpoints to connect to, e.g. ``("tcp/10.0.0.2:7447",)``.
        listen: endpoints to listen on, e.g. ``("tcp/0.0.0.0:7447",)``.
        mode: "peer", "client" or "router"; None keeps the file's mode (or peer).
        overrides: extra ``(key, json5 value)`` pairs inserted last, e.g.
            ``(("adminspace/enabled", "true"),)``.
    """

    config_file: Path | None = None
    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()
    mode: str | None = None
    overrides: tuple[tuple[str, str], ...] = ()

    @property
    def embedded(self) -> bool:
        return self.config_file is None and not self.connect and not self.listen


# zenoh's errors end with the Rust source line that raised them ("... at /root/.cargo/git/
# checkouts/zenoh-.../endpoint.rs:615."), and wrap JSON5 errors in Rust debug syntax.
_RUST_AT = re.compile(r"\s+at\s+\S+\.rs:\d+\.?")
_JSON5_MESSAGE = re.compile(
    r'(?:Json5Err\()?Message \{ msg: "(?P<msg>(?:[^"\\]|\\.)*)", location: '
    r"(?:Some\(Location \{ line: (?P<line>\d+), column: (?P<col>\d+) \}\)|None) \}\)?")
ENDPOINT_FORM = "PROTOCOL/HOST:PORT, e.g. tcp/127.0.0.1:7447"


def zenoh_message(error: object) -> str:
    """A zenoh error as one line for a user: without Rust source paths, Rust debug syntax and
    the multi-line pointers of the JSON5 parser."""

    def message(m: re.Match[str]) -> str:
        where = f" (line {m['line']}, column {m['col']})" if m["line"] else ""
        return m["msg"].replace('\\"', '"') + where

    text = _JSON5_MESSAGE.sub(message, _RUST_AT.sub("", str(error)))
    if "\n" in text:  # the JSON5 parser's " --> LINE:COL", source lines, "^---", "= what"
        at = re.search(r"-->\s*(\d+):(\d+)", text)
        said = [ln.strip()[1:].strip() for ln in text.splitlines() if ln.strip().startswith("=")]
        text = "; ".join(said) or text.splitlines()[0].strip()
        if at:
            text += f" (line {at[1]}, column {at[2]})"
    return text.strip().rstrip(".") or "unknown zenoh error"


def _insert(cfg: zenoh.Config, key: str, value: str, where: str) -> None:
    try:
        cfg.insert_json5(key, value)
    except Exception as e:  # zenoh raises ZError / ValueError with a terse message
        detail = zenoh_message(e)
        if key.endswith("endpoints"):
            raise BusConfigError(f"{where}: bad {key.split('/')[0]} endpoint in {value}: "
                                 f"{detail.split(': ')[0]}; write {ENDPOINT_FORM}") from None
        raise BusConfigError(f"{where}: cannot set {key} = {value}: {detail}") from None


def _endpoints(cfg: zenoh.Config, key: str) -> list[str]:
    try:
        raw = json.loads(cfg.get_json(key))
        mode = json.loads(cfg.get_json("mode")) or "peer"
    except Exception:
        return []
    # A file may give one list, or one list per mode ({"peer": [...], "router": [...]}).
    if isinstance(raw, dict):
        raw = raw.get(mode, [])
    return [str(x) for x in raw] if isinstance(raw, list) else []


def build_config(options: SessionOptions) -> zenoh.Config:
    """The zenoh configuration for ``options``; raises :class:`BusConfigError`."""
    where = "bus options"
    if options.config_file is not None:
        where = str(options.config_file)
        if not options.config_file.is_file():
            raise BusConfigError(f"{where}: no such zenoh configuration file; check the "
                                 "--zenoh-config path") from None
        try:
            cfg = zenoh.Config.from_file(str(options.config_file))
        except Exception as e:
            raise BusConfigError(f"{where}: not a valid zenoh configuration: "
                                 f"{zenoh_message(e)}; fix the file (zenoh's JSON5 "
                                 "configuration)") from None
    else:
        cfg = zenoh.Config()
    if options.mode is not None:
        if options.mode not in _MODES:
            raise BusConfigError(f"{where}: mode {options.mode!r} is not one of {_MODES}")
        _insert(cfg, "mode", json.dumps(options.mode), where)
    if json.loads(cfg.get_json("scouting/multicast/enabled")) is None:
        _insert(cfg, "scouting/multicast/enabled", "false", where)
    if options.config_file is None:
        # Without a file, listen only where asked: the embedded default opens no socket.
        _insert(cfg, "listen/endpoints", json.dumps(list(options.listen)), where)
        _insert(cfg, "connect/endpoints", json.dumps(list(options.connect)), where)
    else:
        if options.listen:
            eps = _endpoints(cfg, "listen/endpoints") + list(options.listen)
            _insert(cfg, "listen/endpoints", json.dumps(eps), where)
        if options.connect:
            eps = _endpoints(cfg, "connect/endpoints") + list(options.connect)
            _insert(cfg, "connect/endpoints", json.dumps(eps), where)
    for key, value in options.overrides:
        _insert(cfg, key, value, where)
    return cfg


def open_session(options: SessionOptions | None = None) -> zenoh.Session:
    """Open a session (blocking while zenoh connects). The caller closes it.

    Raises:
        EndpointInUse: a listen endpoint's port is taken.
        BusConfigError: anything else (the message says what; a client that cannot reach its
            endpoint names it).
    """
    options = options or SessionOptions()
    cfg = build_config(options)
    try:
        return zenoh.open(cfg)
    except Exception as e:
        text = zenoh_message(e)
        if any(m in text.lower() for m in _IN_USE):
            raise EndpointInUse(_bound_endpoint(text, cfg)) from None
        if options.mode == "client" and options.connect and "unable to connect" in text.lower():
            raise BusConfigError(
                f"cannot reach {', '.join(options.connect)}: nothing answers there "
                "(is gcs start running and listening on it?)"
            ) from None
        raise BusConfigError(f"cannot open zenoh session: {text}{_advice(text)}") from None


def _advice(text: str) -> str:
    """What to do about a zenoh session that would not open, from zenoh's words."""
    low = text.lower()
    if "cannot assign requested address" in low or "os error 99" in low:
        return ("; listen on an address of this host, e.g. --listen tcp/127.0.0.1:7447 (this "
                "host only) or tcp/0.0.0.0:7447 (every interface)")
    if "lookup address" in low or "name or service not known" in low:
        return f"; check the endpoint's host name (endpoints are {ENDPOINT_FORM})"
    return ""


def _bound_endpoint(text: str, cfg: zenoh.Config) -> str:
    """The endpoint a bind error is about: the one its message names, else the only one."""
    eps = _endpoints(cfg, "listen/endpoints")
    for ep in eps:
        if ep in text:
            return ep
    return eps[0] if len(eps) == 1 else "a listen endpoint"


async def open_session_async(options: SessionOptions | None = None) -> zenoh.Session:
    """:func:`open_session` off the event loop's thread."""
    return await asyncio.to_thread(open_session, options)


def listen_locators(session: zenoh.Session, timeout_s: float = 2.0) -> list[str]:
    """The locators the session actually listens on (ports resolved), read from its admin
    space. Needs ``adminspace/enabled: true`` in its configuration; [] otherwise."""
    zid = str(session.zid())
    for reply in session.get(f"@/{zid}/*", timeout=timeout_s):
        if reply.ok is None:
            continue
        try:
            info = json.loads(reply.ok.payload.to_string())
        except (ValueError, UnicodeDecodeError):
            continue
        locs = info.get("locators") if isinstance(info, dict) else None
        if isinstance(locs, list):
            return [str(x) for x in locs]
    return []


def on_zenoh_thread(callback: Callable[[Any], Any],
                    drop: Callable[[], Any] | None = None) -> zenoh.handlers.Callback:
    """``callback`` (and ``drop``, when the handler ends: a query's last reply) as a handler
    zenoh calls on its own network thread.

    zenoh-python's default (``indirect``) gives every subscriber, queryable and query its own
    Python thread, woken for each sample: a link bridge serving 250 vehicles ran 500 of them,
    and each command query started a new one (the planner's loop waited in ``Thread.start()``
    for each: control steps 0.8-3 s apart at 1000 vehicles). Use it only for callbacks that do
    a little work and hand the rest to the loop, as ours do (a blocking callback would stall
    zenoh's reception)."""
    return zenoh.handlers.Callback(callback, drop, indirect=False)


@dataclass(frozen=True)
class Qos:
    """Quality of service of one kind of message."""

    congestion_control: zenoh.CongestionControl
    priority: zenoh.Priority
    express: bool
    reliable: bool

    def publisher(self, session: zenoh.Session, key: str) -> zenoh.Publisher:
        return session.declare_publisher(
            key,
            encoding=zenoh.Encoding.APPLICATION_JSON,
            congestion_control=self.congestion_control,
            priority=self.priority,
            express=self.express,
            reliability=zenoh.Reliability.RELIABLE
            if self.reliable
            else zenoh.Reliability.BEST_EFFORT,
        )


# Telemetry and set points are latest-value streams: a stale sample is worthless, so under
# congestion zenoh drops rather than queues, and express skips batching for latency.
QOS_TELEMETRY = Qos(
    congestion_control=zenoh.CongestionControl.DROP,
    priority=zenoh.Priority.DATA_HIGH,
    express=True,
    reliable=False,
)
QOS_SETPOINT = Qos(
    congestion_control=zenoh.CongestionControl.DROP,
    priority=zenoh.Priority.INTERACTIVE_HIGH,
    express=True,
    reliable=False,
)
# Commands, goals, land requests, events and status: each one matters, so block and deliver.
QOS_COMMAND = Qos(
    congestion_control=zenoh.CongestionControl.BLOCK,
    priority=zenoh.Priority.INTERACTIVE_HIGH,
    express=True,
    reliable=True,
)


class Undeclarable(Protocol):
    """A zenoh declaration: publisher, subscriber, queryable, querier, liveliness token."""

    def undeclare(self) -> None: ...


def undeclare(entity: Undeclarable | None) -> None:
    """Withdraw one declaration; one already gone with its closed session is only logged."""
    if entity is None:
        return
    try:
        entity.undeclare()
    except Exception as e:
        log.debug("undeclare %r: %s", entity, e)


def endpoints_arg(values: Sequence[str] | None) -> tuple[str, ...]:
    """Normalise repeated ``--connect``/``--listen`` CLI values (commas allowed)."""
    out: list[str] = []
    for v in values or ():
        out.extend(p.strip() for p in v.split(",") if p.strip())
    return tuple(out)
