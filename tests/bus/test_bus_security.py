"""Zenoh security as shipped in docs/examples/zenoh/: every example parses, and the access-control
examples hold on loopback: only the planner may publish set points or send vehicle commands.

The router runs in this process (a zenoh session in router mode) from the example file, with
only its listen endpoint and file paths overridden; the planner, the link and an operator are
clients configured from the example client files. Every rule of the policies, tried by each
identity it forbids: tests/bus/test_bus_acl_rules.py.
"""

from __future__ import annotations

import asyncio
import json
import shutil
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import zenoh

from gcs.bus.clients import query_status, send_goal
from gcs.bus.keys import KeySpace
from gcs.bus.link_bridge import LinkBridge
from gcs.bus.planner_side import PlannerBus
from gcs.bus.remote import BusFleet
from gcs.bus.schema import Setpoint, encode
from gcs.bus.session import (
    QOS_COMMAND,
    BusConfigError,
    SessionOptions,
    build_config,
    listen_locators,
    open_session,
)
from gcs.mission.status import MissionStatus, Phase
from links.base import CommandError
from links.memory import MemoryLink
from tests.support.aio import run
from tests.support.bus import ADMIN, wait_until
from tests.support.zenoh_security import make_pki

pytestmark = pytest.mark.timeout(180)

EXAMPLES = Path(__file__).resolve().parents[2] / "docs" / "examples" / "zenoh"
KEYS = KeySpace.for_mission("secure")


@pytest.mark.parametrize("path", sorted(EXAMPLES.glob("*.json5")), ids=lambda p: p.name)
def test_example_configs_parse(path):
    zenoh.Config.from_file(str(path))
    cfg = build_config(SessionOptions(config_file=path))
    assert json.loads(cfg.get_json("scouting/multicast/enabled")) is False


def _j(value: object) -> str:
    return json.dumps(value)


ClientFactory = Callable[[str], zenoh.Session]


async def _only_the_planner_commands(client: ClientFactory) -> None:
    """Planner, link and operator as clients of one ACL router; see the module docstring."""
    opened: list[zenoh.Session] = []

    def open_client(who: str) -> zenoh.Session:
        s = client(who)
        opened.append(s)
        return s

    try:
        link_s, planner_s, operator_s = (open_client(w) for w in ("link-1", "planner", "operator"))
        seen_by_link: list[tuple[str, bytes]] = []  # one subscriber: arrival order is kept
        link_s.declare_subscriber(
            f"{KEYS.prefix}/**",
            lambda s: seen_by_link.append((str(s.key_expr), s.payload.to_bytes())),
        )
        link = MemoryLink(["v1"])
        goals: list[object] = []
        async with (
            LinkBridge(link_s, link, KEYS, name="link-1"),
            PlannerBus(planner_s, KEYS, ["v1"], on_goal=goals.append, on_land=print) as planner,
            BusFleet(operator_s, KEYS, ["v1"], command_timeout_s=2.0) as rogue,
        ):
            h = planner.fleet.handles["v1"]
            v1 = link.vehicle("v1")

            def connected():
                v1.report([0.0, 0.0, 1.0])
                return h.connected()

            await wait_until(connected)  # state, liveliness and subscriptions pass the router

            def applied():
                h.set_velocity(np.array([1.0, 0.0, 0.0]))
                return v1.last_velocity is not None

            await wait_until(applied)  # the planner's set points are allowed
            await h.arm()  # and so are its commands
            assert v1.commands == [("arm", None)]
            planner.publish_status(MissionStatus(mission="secure", phase=Phase.GOALS))
            got = await query_status(SessionOptions(), KEYS, session=operator_s)
            assert got.to_status().phase is Phase.GOALS  # the operator may read the status

            # The operator's set point is dropped at the router; its goal (a marker on the same
            # ingress, same priority) goes through, to the planner and to the link.
            pub = QOS_COMMAND.publisher(operator_s, KEYS.setpoint("v1"))
            await wait_until(lambda: pub.matching_status.matching)
            rogue_sp = Setpoint(vehicle_id="v1", seq=999, velocity=(9.0, 9.0, 9.0), sent_s=2.0)
            pub.put(encode(rogue_sp))
            await send_goal(SessionOptions(), KEYS, 5.0, 5.0, 5.0, session=operator_s)
            await wait_until(lambda: any(k == KEYS.goal for k, _ in seen_by_link))
            await wait_until(lambda: goals)
            sps = [p for k, p in seen_by_link if k == KEYS.setpoint("v1")]
            assert encode(rogue_sp) not in sps
            np.testing.assert_allclose(v1.last_velocity, [1.0, 0.0, 0.0])

            # The operator's commands are dropped too: no reply, the vehicle never hears it.
            with pytest.raises(CommandError):
                await rogue.handles["v1"].arm()
            assert v1.commands == [("arm", None)]
            # The rogue's own set point stream never reaches the vehicle either.
            n = v1.setpoints
            rogue.handles["v1"].set_velocity(np.array([7.0, 7.0, 7.0]))
            await send_goal(SessionOptions(), KEYS, 6.0, 6.0, 6.0, session=operator_s)
            await wait_until(lambda: sum(k == KEYS.goal for k, _ in seen_by_link) >= 2)
            await asyncio.sleep(0)
            assert v1.setpoints == n
    finally:
        for s in reversed(opened):
            s.close()


def test_usrpwd_and_acl_only_the_planner_commands():
    router = open_session(
        SessionOptions(
            config_file=EXAMPLES / "router-usrpwd-acl.json5",
            overrides=(
                *ADMIN,
                ("listen/endpoints", _j(["tcp/127.0.0.1:0"])),
                ("transport/auth/usrpwd/dictionary_file", _j(str(EXAMPLES / "credentials.txt"))),
            ),
        )
    )
    try:
        ep = listen_locators(router)[0]

        def client(who: str, password: str | None = None) -> zenoh.Session:
            over = [("connect/endpoints", _j([ep]))]
            if password is not None:
                over.append(("transport/auth/usrpwd/password", _j(password)))
            return open_session(
                SessionOptions(
                    config_file=EXAMPLES / f"client-usrpwd-{who}.json5",
                    overrides=tuple(over),
                )
            )

        run(_only_the_planner_commands(client), timeout_s=150.0)
        with pytest.raises(BusConfigError):
            client("planner", password="wrong").close()
        with pytest.raises(BusConfigError):  # no credentials at all
            open_session(SessionOptions(connect=(ep,), mode="client")).close()
    finally:
        router.close()


@pytest.mark.skipif(shutil.which("openssl") is None, reason="needs the openssl command")
def test_mtls_and_acl_by_certificate_name(tmp_path):
    make_pki(tmp_path)
    tls = "transport/link/tls/"
    router = open_session(
        SessionOptions(
            config_file=EXAMPLES / "router-mtls-acl.json5",
            overrides=(
                *ADMIN,
                ("listen/endpoints", _j(["tls/127.0.0.1:0"])),
                (tls + "root_ca_certificate", _j(str(tmp_path / "ca.pem"))),
                (tls + "listen_certificate", _j(str(tmp_path / "router.pem"))),
                (tls + "listen_private_key", _j(str(tmp_path / "router.key"))),
            ),
        )
    )
    try:
        port = listen_locators(router)[0].rsplit(":", 1)[1]
        ep = f"tls/localhost:{port}"  # the name the router's certificate carries

        def client(who: str) -> zenoh.Session:
            return open_session(
                SessionOptions(
                    config_file=EXAMPLES / f"client-mtls-{who}.json5",
                    overrides=(
                        ("connect/endpoints", _j([ep])),
                        (tls + "root_ca_certificate", _j(str(tmp_path / "ca.pem"))),
                        (tls + "connect_certificate", _j(str(tmp_path / f"{who}.pem"))),
                        (tls + "connect_private_key", _j(str(tmp_path / f"{who}.key"))),
                    ),
                )
            )

        run(_only_the_planner_commands(client), timeout_s=150.0)
        # A client that trusts the CA but has no certificate of its own is refused.
        with pytest.raises(BusConfigError):
            open_session(
                SessionOptions(
                    config_file=EXAMPLES / "client-tls.json5",
                    overrides=(
                        ("connect/endpoints", _j([ep])),
                        (tls + "root_ca_certificate", _j(str(tmp_path / "ca.pem"))),
                    ),
                )
            ).close()
    finally:
        router.close()
