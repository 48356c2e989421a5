"""Every rule of the shipped access-control policies, tried by an identity it forbids.

The router runs the example file (docs/examples/zenoh/router-{usrpwd,mtls}-acl.json5) in this
process; planner, link-1 (v1..v4), link-2 (v5..v8), operator and observer are clients configured
from the example client files. For each rule, the identities it forbids try it and are refused at
the router, and the identity it allows passes.

How a refusal is shown without waiting an arbitrary time: after its forbidden message, the
intruder does something it may do that crosses the router to the watcher on the same path (a
status query answered by the planner's session, or a status put seen by the observer); once
that arrived, the forbidden message would have arrived before it. Nothing here measures speed.
"""

from __future__ import annotations

import asyncio
import json
import shutil
import time
import uuid
from collections import defaultdict
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np
import pytest
import zenoh

from gcs.bus.keys import KeySpace
from gcs.bus.link_bridge import LinkBridge
from gcs.bus.remote import BusFleet
from gcs.bus.schema import CommandName
from gcs.bus.session import BusConfigError, SessionOptions, open_session
from links.base import CommandError
from links.memory import MemoryLink
from tests.support.aio import run
from tests.support.bus import wait_until
from tests.support.zenoh_security import (
    EXAMPLES,
    IDENTITIES,
    AclRouter,
    make_pki,
    open_acl_client,
    open_acl_router,
)

pytestmark = pytest.mark.timeout(240)

KEYS = KeySpace.for_mission("acl")
LINK_1 = ["v1", "v2", "v3", "v4"]
LINK_2 = ["v5", "v6", "v7", "v8"]


@dataclass
class Bus:
    """The router, one session per identity, and what each session received."""

    router: AclRouter
    s: dict[str, zenoh.Session]
    received: dict[str, list[tuple[str, bytes]]] = field(default_factory=lambda: defaultdict(list))
    tokens: dict[str, list[tuple[str, zenoh.SampleKind]]] = field(
        default_factory=lambda: defaultdict(list)
    )
    keep: list[object] = field(default_factory=list)

    def seen(self, payload: bytes, but: str) -> list[str]:
        """The sessions other than ``but`` that received ``payload``."""
        return [
            who
            for who, got in self.received.items()
            if who != but and any(p == payload for _, p in got)
        ]

    def got(self, who: str, payload: bytes) -> bool:
        return any(p == payload for _, p in self.received[who])

    def token_seen(self, key: str, but: str = "") -> bool:
        """A session other than ``but`` saw the token ``key`` appear."""
        return any(
            k == key and kind == zenoh.SampleKind.PUT
            for who, got in self.tokens.items()
            if who != but
            for k, kind in got
        )

    def forget(self) -> None:
        self.received.clear()
        self.tokens.clear()


FLAVOURS = [
    "usrpwd",
    pytest.param(
        "mtls",
        marks=pytest.mark.skipif(
            shutil.which("openssl") is None, reason="needs the openssl command"
        ),
    ),
]


@pytest.fixture(scope="module", params=FLAVOURS)
def bus(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Bus]:
    pki = None
    if request.param == "mtls":
        pki = tmp_path_factory.mktemp("pki")
        make_pki(pki)
    router = open_acl_router(request.param, pki)
    sessions: dict[str, zenoh.Session] = {}
    try:
        for who in IDENTITIES:
            sessions[who] = open_acl_client(router, who)
        b = Bus(router, sessions)
        for who, s in sessions.items():
            b.keep.append(
                s.declare_subscriber(
                    f"{KEYS.prefix}/**",
                    lambda x, who=who: b.received[who].append(
                        (str(x.key_expr), x.payload.to_bytes())
                    ),
                )
            )
        for who in ("planner", "observer"):
            b.keep.append(
                sessions[who]
                .liveliness()
                .declare_subscriber(
                    f"{KEYS.prefix}/**",
                    lambda x, who=who: b.tokens[who].append((str(x.key_expr), x.kind)),
                    history=True,
                )
            )
        # The planner's status server: the marker every other identity may use.
        b.keep.append(
            sessions["planner"].declare_queryable(
                KEYS.status_query, lambda q: q.reply(KEYS.status_query, b"status")
            )
        )
        yield b
    finally:
        for s in sessions.values():
            s.close()
        router.close()


@pytest.fixture(autouse=True)
def _fresh_records(request: pytest.FixtureRequest) -> None:
    """Each test judges only what arrived during it (the sessions live for the module)."""
    if "bus" in request.fixturenames:
        request.getfixturevalue("bus").forget()


def _tag(what: str) -> bytes:
    """A payload no other test sends (the router does not read payloads)."""
    tag = {"v": 1, "test": what, "id": uuid.uuid4().hex, "sent_s": time.time()}
    return json.dumps(tag).encode()


async def _get(
    s: zenoh.Session, key: str, payload: bytes | None = None, timeout_s: float = 3.0
) -> list[bytes]:
    """The ok replies to one query (every reply: no consolidation)."""

    def ask() -> list[bytes]:
        return [
            r.ok.payload.to_bytes()
            for r in s.get(
                key, payload=payload, timeout=timeout_s, consolidation=zenoh.ConsolidationMode.NONE
            )
            if r.ok is not None
        ]

    return await asyncio.to_thread(ask)


async def settle(b: Bus, who: str) -> None:
    """Return once everything ``who`` sent so far has crossed the router (see the docstring)."""
    if who == "planner":
        marker = _tag("marker")
        b.s["planner"].put(KEYS.status, marker)
        await wait_until(lambda: b.got("observer", marker))
        return
    assert await _get(b.s[who], KEYS.status_query) == [b"status"], f"{who} cannot ask the status"


# --- set points: the planner only -----------------------------------------------------------


def test_only_the_planner_publishes_set_points(bus: Bus) -> None:
    async def main() -> None:
        key = KEYS.setpoint("v1")
        for who in ("operator", "observer", "link-1", "link-2"):
            rogue = _tag(f"set point at 3 m/s from {who}")
            bus.s[who].put(key, rogue)
            await settle(bus, who)
            assert bus.seen(rogue, but=who) == [], f"{who}'s set point crossed the router"
        ok = _tag("set point from the planner")
        bus.s["planner"].put(key, ok)
        await wait_until(lambda: bus.got("link-1", ok) and bus.got("observer", ok))

    run(main())


# --- vehicle commands, emergency_stop included: the planner only --------------------------


def test_only_the_planner_commands_vehicles(bus: Bus) -> None:
    async def main() -> None:
        one, two = MemoryLink(LINK_1), MemoryLink(LINK_2)
        async with (
            LinkBridge(bus.s["link-1"], one, KEYS, name="link-1"),
            LinkBridge(bus.s["link-2"], two, KEYS, name="link-2"),
            BusFleet(bus.s["planner"], KEYS, LINK_1 + LINK_2, command_timeout_s=5.0) as planner,
        ):
            await wait_until(lambda: planner.handles["v1"].alive and planner.handles["v5"].alive)
            # A link commanding its own vehicle is a local call in its own process: the cases
            # that cross the router are the other identities, and a link for the other's.
            attempts = [("operator", "v1"), ("observer", "v1"), ("link-2", "v1"), ("link-1", "v5")]
            for who, vid in attempts:
                async with BusFleet(bus.s[who], KEYS, [vid], command_timeout_s=3.0) as rogue:
                    for cmd in (CommandName.EMERGENCY_STOP, CommandName.LAND, CommandName.ARM):
                        with pytest.raises(CommandError):
                            await rogue.command(vid, cmd)
            assert one.vehicle("v1").commands == [] and two.vehicle("v5").commands == []
            await planner.handles["v1"].emergency_stop()  # the planner's pass
            await planner.handles["v5"].emergency_stop()
            assert one.vehicle("v1").commands == [("emergency_stop", None)]
            assert two.vehicle("v5").commands == [("emergency_stop", None)]

    run(main())


# --- goals, land requests and the emergency stop key: operators and the planner -------------


@pytest.mark.parametrize("leaf", ["goal", "land", "estop"])
def test_only_operators_and_the_planner_send_goals_land_and_estop(bus: Bus, leaf: str) -> None:
    key = f"{KEYS.prefix}/{leaf}"

    async def main() -> None:
        asked: list[bytes] = []

        def serve(q: zenoh.Query) -> None:  # an acknowledged request, as a query
            asked.append(q.payload.to_bytes() if q.payload is not None else b"")
            q.reply(key, b"accepted")

        server = bus.s["planner"].declare_queryable(key, serve)
        try:
            for who in ("observer", "link-1", "link-2"):
                rogue = _tag(f"{leaf} from {who}")
                bus.s[who].put(key, rogue)
                assert await _get(bus.s[who], key, rogue) == []  # the query is refused too
                await settle(bus, who)
                assert bus.seen(rogue, but=who) == [], f"{who}'s {leaf} crossed the router"
                assert rogue not in asked
            ok = _tag(f"{leaf} from the operator")
            bus.s["operator"].put(key, ok)
            await wait_until(lambda: bus.got("planner", ok))
            assert await _get(bus.s["operator"], key, ok) == [b"accepted"]
            mine = _tag(f"{leaf} from the planner")
            bus.s["planner"].put(key, mine)
            await wait_until(lambda: bus.got("observer", mine))
        finally:
            server.undeclare()

    run(main())


# --- a link's own vehicles only: state, liveliness tokens, command servers -----------------


def test_a_link_publishes_state_only_for_its_own_vehicles(bus: Bus) -> None:
    async def main() -> None:
        attempts = [
            ("link-1", "v5"),
            ("link-1", "v8"),
            ("link-2", "v1"),
            ("operator", "v1"),
            ("observer", "v2"),
            ("planner", "v3"),
        ]
        for who, vid in attempts:
            rogue = _tag(f"state of {vid} from {who}: disconnected")
            bus.s[who].put(KEYS.state(vid), rogue)
            await settle(bus, who)
            assert bus.seen(rogue, but=who) == [], f"{who}'s state for {vid} crossed the router"
        for who, vid in (("link-1", "v4"), ("link-2", "v5")):
            ok = _tag(f"state of {vid} from {who}")
            bus.s[who].put(KEYS.state(vid), ok)
            await wait_until(lambda ok=ok: bus.got("planner", ok))

    run(main())


def test_a_link_holds_tokens_only_for_its_own_vehicles(bus: Bus) -> None:
    async def main() -> None:
        attempts = [
            ("link-1", KEYS.alive("v8")),
            ("link-1", KEYS.link("link-2")),
            ("link-2", KEYS.alive("v2")),
            ("operator", KEYS.alive("v1")),
            ("observer", KEYS.alive("v3")),
            ("planner", KEYS.alive("v6")),
        ]
        held = []
        for who, key in attempts:
            held.append(bus.s[who].liveliness().declare_token(key))
            await settle(bus, who)

        # The router's own table, asked after every declaration above crossed it (by a
        # session other than the intruder: a session's own tokens are answered locally).
        def tokens(asker: str) -> list[str]:
            return [
                str(r.ok.key_expr)
                for r in bus.s[asker].liveliness().get(f"{KEYS.prefix}/**", timeout=3.0)
                if r.ok is not None
            ]

        for who, key in attempts:
            asker = "observer" if who != "observer" else "planner"
            known = await asyncio.to_thread(tokens, asker)
            assert key not in known and not bus.token_seen(key, but=who), f"{who} holds {key}"
        mine = [
            bus.s["link-1"].liveliness().declare_token(KEYS.alive("v1")),
            bus.s["link-2"].liveliness().declare_token(KEYS.link("link-2")),
        ]
        await wait_until(
            lambda: bus.token_seen(KEYS.alive("v1")) and bus.token_seen(KEYS.link("link-2"))
        )
        for t in held + mine:
            t.undeclare()

    run(main())


def test_a_link_serves_commands_only_for_its_own_vehicles(bus: Bus) -> None:
    async def main() -> None:
        served: list[tuple[str, str]] = []

        def server(who: str):
            def serve(q: zenoh.Query) -> None:
                served.append((who, str(q.key_expr)))
                q.reply(str(q.key_expr), who.encode())

            return serve

        forbidden = [
            ("link-1", KEYS.cmd("v5")),
            ("link-1", KEYS.cmd("v6")),
            ("link-1", f"{KEYS.prefix}/vehicle/*/cmd"),
            ("link-2", KEYS.cmd("v1")),
            ("operator", KEYS.cmd("v1")),
            ("observer", KEYS.cmd("v5")),
        ]
        declared = [bus.s[who].declare_queryable(key, server(who)) for who, key in forbidden]
        declared += [
            bus.s["link-1"].declare_queryable(KEYS.cmd("v1"), server("link-1")),
            bus.s["link-2"].declare_queryable(KEYS.cmd("v5"), server("link-2")),
        ]
        try:
            for who in {w for w, _ in forbidden}:
                await settle(bus, who)
            # The planner asks: each vehicle's own link answers, nobody else hears the query.
            # (link-1's wildcard server sits in link-1's session: a query the router routes
            # to link-1 for its own v1 reaches it there too, and it may answer for v1.)
            assert set(await _get(bus.s["planner"], KEYS.cmd("v1"))) == {b"link-1"}
            assert await _get(bus.s["planner"], KEYS.cmd("v5")) == [b"link-2"]
            assert await _get(bus.s["planner"], KEYS.cmd("v6")) == []  # served by no one allowed
            wrong = [
                (w, k)
                for w, k in served
                if not (w == "link-1" and k == KEYS.cmd("v1"))
                and not (w == "link-2" and k == KEYS.cmd("v5"))
            ]
            assert [x for x in wrong if x != ("link-1", KEYS.cmd("v1"))] == []
        finally:
            for q in declared:
                q.undeclare()

    run(main())


def test_a_bridge_claiming_another_links_vehicle_gets_nothing_through(bus: Bus) -> None:
    """The issue's finding: link-1 published state for v2, held v8's token and answered v2's
    commands. Here link-1's bridge claims v5 (link-2's) beside its own v1."""

    async def main() -> None:
        link = MemoryLink(["v1", "v5"])
        async with (
            LinkBridge(bus.s["link-1"], link, KEYS, name="link-1"),
            BusFleet(bus.s["planner"], KEYS, ["v1", "v5"], command_timeout_s=3.0) as planner,
        ):

            def reported() -> bool:
                for vid in ("v1", "v5"):
                    link.vehicle(vid).report([1.0, 1.0, 1.0])
                return planner.handles["v1"].connected()

            await wait_until(reported)
            await settle(bus, "link-1")
            v5 = planner.handles["v5"]
            assert not v5.alive and v5.state is None and not v5.connected()
            with pytest.raises(CommandError, match="no reply"):
                await v5.arm()
            assert link.vehicle("v5").commands == []
            await planner.handles["v1"].arm()
            assert link.vehicle("v1").commands == [("arm", None)]

    run(main())


# --- authentication and the two flavours -----------------------------------------------------


def test_unknown_or_unauthenticated_clients_are_refused(bus: Bus) -> None:
    if bus.router.flavour == "usrpwd":
        with pytest.raises(BusConfigError):
            open_acl_client(bus.router, "operator", password="wrong").close()
    with pytest.raises(BusConfigError):
        open_session(
            SessionOptions(
                connect=(bus.router.endpoint,),
                mode="client",
                overrides=(("connect/timeout_ms", "3000"),),
            )
        ).close()


def test_both_flavours_hold_the_same_policy() -> None:
    def policy(name: str, field: str) -> dict:
        acl = json.loads(zenoh.Config.from_file(str(EXAMPLES / name)).get_json("access_control"))
        acl["subjects"] = {s["id"]: s[field] for s in acl["subjects"]}
        return acl

    usr = policy("router-usrpwd-acl.json5", "usernames")
    assert usr == policy("router-mtls-acl.json5", "cert_common_names")
    assert usr["enabled"] is True and usr["default_permission"] == "deny"
    assert usr["subjects"] == {
        "everyone": None,
        "planner": ["planner"],
        "link-1": ["link-1"],
        "link-2": ["link-2"],
        "operators": ["operator"],
    }
    # Every identity has a client file in both flavours (the observer: no subject but everyone).
    for who in IDENTITIES:
        for flavour in ("usrpwd", "mtls"):
            assert (EXAMPLES / f"client-{flavour}-{who}.json5").is_file()


def test_set_points_still_fly_under_the_policy(bus: Bus) -> None:
    """The authorised path end to end: the planner's set point reaches link-1's vehicle."""

    async def main() -> None:
        link = MemoryLink(["v2"])
        async with (
            LinkBridge(bus.s["link-1"], link, KEYS, name="link-1"),
            BusFleet(bus.s["planner"], KEYS, ["v2"]) as planner,
        ):
            h, v2 = planner.handles["v2"], link.vehicle("v2")

            def applied() -> bool:
                v2.report([1.0, 1.0, 1.0])
                if h.connected():
                    h.set_velocity(np.array([0.2, 0.0, 0.0]))
                return v2.last_velocity is not None

            await wait_until(applied)
            np.testing.assert_allclose(v2.last_velocity, [0.2, 0.0, 0.0])

    run(main())


def test_a_link_learns_that_a_planner_serves_the_status(bus: Bus) -> None:
    """A link bridge resends its vehicles' JSON states when a planner appears, which it sees
    as a status queryable matching its querier (gcs.bus.link_bridge): the policy lets that
    declaration reach a link, which never queries."""

    async def main() -> None:
        q = bus.s["link-1"].declare_querier(KEYS.status_query)
        try:
            await wait_until(lambda: q.matching_status.matching)
        finally:
            q.undeclare()

    run(main())
