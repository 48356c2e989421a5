"""The syntax of a vehicle's link URI, checked when a mission loads.

Every command that reads a mission (``gcs simulate``, ``gcs sim --mission``, ``gcs link``,
``gcs start``, ``gcs status --mission``, ...) then refuses a URI its link would refuse, with the
usual one-line mission error, instead of ``gcs start`` alone failing when it opens the link.

The link packages parse their URIs themselves (:func:`links.mavlink.options.parse_endpoint`,
cflib's radio and UDP drivers); importing them here would load pymavlink or cflib with every
mission. So this module keeps its own small table, one syntax per scheme of
:func:`links.registry.known_schemes`; ``tests/mission/test_mission_uris.py`` checks that the
table covers every shipped scheme and agrees with the links' own parsers.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from urllib.parse import SplitResult, parse_qs, urlsplit

__all__ = ["SYNTAX", "check_link_uri"]

_RATES = ("250K", "1M", "2M")
_ADDRESS = re.compile(r"[0-9A-Fa-f]{1,10}")


def _options(parts: SplitResult, known: tuple[str, ...]) -> dict[str, str]:
    """The ``?name=value`` options: known names, each once, with a value (the values are the
    link's to read: a ``signing`` key file is opened only when the link is)."""
    query = parse_qs(parts.query, keep_blank_values=True)
    unknown = sorted(set(query) - set(known) - {"origin"})  # origin: refused by the caller
    if unknown:
        allowed = ", ".join(f"?{k}=" for k in known) or "none"
        raise ValueError(f"unknown link option(s) {', '.join(unknown)} (known: {allowed})")
    for name, values in query.items():
        if len(values) > 1:
            raise ValueError(f"link option {name} given {len(values)} times")
        if not values[0]:
            raise ValueError(f"link option {name} needs a value")
    return {k: v[0] for k, v in query.items()}


def _host_port(parts: SplitResult, scheme: str, *, port_zero: bool) -> None:
    try:
        port = parts.port
    except ValueError:
        raise ValueError(f"expected {scheme}://HOST:PORT with a port 0..65535") from None
    if not parts.hostname or port is None:
        raise ValueError(f"expected {scheme}://HOST:PORT")
    if port == 0 and not port_zero:
        raise ValueError(f"{scheme}:// needs a port 1..65535 (port 0, any free port, is for "
                         "udpin:// only)")


def _ip(scheme: str, port_zero: bool = False) -> Callable[[SplitResult], None]:
    def check(parts: SplitResult) -> None:
        _host_port(parts, scheme, port_zero=port_zero)
        _options(parts, ("signing",))

    return check


def _serial(parts: SplitResult) -> None:
    if not (parts.netloc + parts.path):
        raise ValueError("expected serial://DEVICE, e.g. serial:///dev/ttyUSB0?baud=57600")
    baud = _options(parts, ("baud", "signing")).get("baud")
    if baud is not None and not (baud.isdigit() and int(baud) > 0):
        raise ValueError(f"link option baud: expected a positive integer, got {baud!r}")


def _crazyflie_udp(parts: SplitResult) -> None:
    _host_port(parts, "udp", port_zero=False)
    _options(parts, ())


def _radio(parts: SplitResult) -> None:
    usage = "expected radio://DONGLE/CHANNEL/RATE/ADDRESS, e.g. radio://0/80/2M/E7E7E7E701"
    dongle = parts.netloc
    if not dongle.isalnum():
        raise ValueError(f"{usage} (DONGLE: the Crazyradio's number 0, 1, ... or its serial)")
    path = parts.path.strip("/").split("/") if parts.path.strip("/") else []
    if not 1 <= len(path) <= 3:
        raise ValueError(usage)
    if not (path[0].isdigit() and 0 <= int(path[0]) <= 125):
        raise ValueError(f"{usage} (CHANNEL: 0..125, not {path[0]!r})")
    if len(path) > 1 and path[1].upper() not in _RATES:
        raise ValueError(f"{usage} (RATE: {', '.join(_RATES)}, not {path[1]!r})")
    if len(path) > 2 and not _ADDRESS.fullmatch(path[2]):
        raise ValueError(f"{usage} (ADDRESS: up to 10 hex digits, not {path[2]!r})")
    rate_limit = _options(parts, ("rate_limit",)).get("rate_limit")
    if rate_limit is not None and not rate_limit.isdigit():
        raise ValueError(f"link option rate_limit: expected packets per second, got "
                         f"{rate_limit!r}")


# scheme -> the check of the rest of the URI (raises ValueError saying what is wrong). One entry
# per scheme of links.registry.known_schemes() (a test holds the two together).
SYNTAX: dict[str, Callable[[SplitResult], None]] = {
    "udpin": _ip("udpin", port_zero=True),
    "udpout": _ip("udpout"),
    "tcp": _ip("tcp"),
    "serial": _serial,
    "radio": _radio,
    "udp": _crazyflie_udp,
}


def check_link_uri(uri: str) -> None:
    """Raise ValueError (what is wrong, and the form expected) unless ``uri`` is a well-formed
    URI of a shipped link. ``sim://`` URIs and unknown schemes are the caller's to judge."""
    parts = urlsplit(uri)
    check = SYNTAX.get(parts.scheme.lower())
    if check is not None:
        check(parts)
