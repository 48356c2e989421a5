"""The mission's own table of link URI syntax (gcs/mission/uris.py) agrees with the links: it
covers every shipped scheme, and it refuses what the links' own parsers refuse."""

from __future__ import annotations

import pytest

from gcs.mission.uris import SYNTAX, check_link_uri
from links.registry import known_schemes

MAVLINK_URIS = [
    "udpin://0.0.0.0:14540", "udpin://127.0.0.1:0", "udpout://127.0.0.1:14550",
    "tcp://127.0.0.1:5760", "serial:///dev/ttyUSB0", "serial:///dev/ttyUSB0?baud=921600",
    "udpin://0.0.0.0:14540?signing=k.key",
    "udpin://0.0.0.0:x", "udpin://0.0.0.0", "udpin://:14540", "udpout://127.0.0.1:0",
    "tcp://127.0.0.1:70000", "serial://", "serial:///dev/ttyUSB0?baud=fast",
    "serial:///dev/ttyUSB0?baud=0", "udpin://0.0.0.0:14540?sign=k",
    "udpin://0.0.0.0:14540?signing=", "udpin://0.0.0.0:14540?signing=a&signing=b",
]

CRAZYFLIE_URIS = [
    "radio://0/80/2M/E7E7E7E701", "radio://0/80/250K", "radio://1/0/1M/E7", "radio://0", "radio://0/80",
    "radio://0/80/2M/E7E7E7E701?rate_limit=100", "udp://127.0.0.1:19850",
    "radio://0/abc/2M", "radio://0/80/2M/XYZ", "radio://0/80/2M/E7E7E7E701E7",
]


def test_every_shipped_scheme_has_a_syntax() -> None:
    assert sorted(SYNTAX) == sorted(known_schemes())


def _accepts(uri: str) -> bool:
    try:
        check_link_uri(uri)
    except ValueError:
        return False
    return True


@pytest.mark.parametrize("uri", MAVLINK_URIS)
def test_agrees_with_the_mavlink_link(uri: str) -> None:
    from links.mavlink.options import parse_endpoint

    try:
        parse_endpoint(uri)
        link_accepts = True
    except ValueError:
        link_accepts = False
    assert _accepts(uri) == link_accepts


@pytest.mark.parametrize("uri", [u for u in CRAZYFLIE_URIS if u.startswith("radio")])
def test_agrees_with_cflibs_radio_driver(uri: str) -> None:
    from cflib.crtp.radiodriver import RadioDriver

    try:
        RadioDriver.parse_uri(uri)
        cflib_accepts = True
    except Exception:  # cflib raises bare Exception and ValueError
        cflib_accepts = False
    # cflib is lenient where the firmware is not (an address over 5 bytes, a rate it maps to
    # 2M); the mission may refuse more than cflib, never less.
    assert not _accepts(uri) or cflib_accepts


def test_loose_radio_uris_cflib_would_misread_are_refused() -> None:
    for uri in ("radio://0/80/3M/E7E7E7E701", "radio://0/200/2M", "radio://0/80/2M/E7E7E7E701E7",
                "radio:///80/2M"):
        assert not _accepts(uri), uri


def test_sim_and_unknown_schemes_are_the_callers() -> None:
    check_link_uri("sim://")
    check_link_uri("sim://crazyflie")
    check_link_uri("upd://x")
