"""The link registry: every shipped scheme known statically, protocol stacks loaded on first use."""

from __future__ import annotations

import subprocess
import sys

import pytest

import links.base
from links.mavlink import MavlinkLink
from links.registry import (
    LinkRegistry,
    LinkTarget,
    UnknownScheme,
    default_registry,
    known_schemes,
    protocol_of,
    schemes_of,
)


def test_known_schemes() -> None:
    assert known_schemes() == ("udpin", "udpout", "tcp", "serial", "radio", "udp")
    assert schemes_of("links.mavlink") == ("udpin", "udpout", "tcp", "serial")
    assert schemes_of("links.crazyflie") == ("radio", "udp")
    assert protocol_of("udpin://0.0.0.0:14540") == "links.mavlink"
    assert protocol_of("RADIO") == "links.crazyflie"
    assert protocol_of("sim://") is None
    assert LinkTarget is links.base.LinkTarget


def test_building_a_registry_loads_no_protocol_stack(repo_root) -> None:
    code = (
        "import sys\n"
        "from links.registry import default_registry, known_schemes\n"
        "reg = default_registry()\n"
        "assert set(reg.factories) == set(known_schemes()), reg.factories\n"
        "loaded = sorted(m for m in sys.modules if m.split('.')[0] in ('pymavlink', 'cflib'))\n"
        "assert not loaded, loaded\n"
        "reg.open('udpin://127.0.0.1:0', [])\n"
        "assert 'pymavlink' in sys.modules and 'cflib' not in sys.modules\n"
    )
    subprocess.run([sys.executable, "-c", code], cwd=repo_root, check=True, timeout=60)


def test_default_registry_opens_and_refuses() -> None:
    reg = default_registry()
    link = reg.open("udpin://127.0.0.1:0", [LinkTarget("a", 1)], loss_timeout_s=0.5)
    assert isinstance(link, MavlinkLink) and link.options.loss_timeout_s == 0.5
    with pytest.raises(UnknownScheme, match=r"known: .*udpin://"):
        reg.open("carrier-pigeon://coop", [LinkTarget("a", 1)])
    with pytest.raises(UnknownScheme, match="known: none"):
        LinkRegistry().open("udpin://127.0.0.1:0", [LinkTarget("a", 1)])
