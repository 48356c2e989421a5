"""Issue 11's bus attack on a flying mission: an outside zenoh client on the planner's listen
endpoint publishes 2 s of false ``vehicle_state`` for one vehicle mid-flight (on main it was
dropped and told to land in 3 of 4 runs). Now nobody is lost and the mission completes safely.
A stream-reading forger (the "copycat") is detected and counted but still believed, and its
offset positions can still get the vehicle dropped (by the estimator's gate): on an open bus
only access control stops it. A real-time mission (about 30 s each): heavy."""

from __future__ import annotations

import asyncio
import json
import time
from pathlib import Path

import pytest
import zenoh

from gcs.app.service import ServiceOptions, run_service
from gcs.bus.keys import KeySpace
from gcs.bus.schema import VehicleState, encode
from gcs.bus.session import SessionOptions, open_session_async
from gcs.mission import load_mission
from gcs.mission.status import Phase
from tests.support.net import free_tcp_port

ROOT = Path(__file__).resolve().parents[2]
SHORT = ROOT / "missions" / "short.yaml"


async def _false_states(
    endpoint: str, keys: KeySpace, vid: str, attack: str, duration_s: float
) -> int:
    """Publish false states for ``vid`` from a client of ``endpoint``; returns how many."""
    s = await open_session_async(SessionOptions(connect=(endpoint,), mode="client"))
    latest: list[dict] = []
    sub = s.declare_subscriber(
        keys.state(vid), lambda x: latest.append(json.loads(x.payload.to_bytes()))
    )
    pub = s.declare_publisher(keys.state(vid), congestion_control=zenoh.CongestionControl.DROP)
    sent = 0
    loop = asyncio.get_running_loop()
    end = loop.time() + duration_s
    try:
        while loop.time() < end:
            if attack == "naive":
                seq, source, x = sent, "", 5.5  # a wall of the room, "disconnected"
            elif latest:  # copycat: answer each of the bridge's states with a forgery
                last = latest[-1]
                seq, source, x = last["seq"] + 1, last["source"], last["position"][0] + 0.3
            else:
                await asyncio.sleep(0.002)
                continue
            pub.put(
                encode(
                    VehicleState(
                        vehicle_id=vid,
                        seq=seq,
                        stamp_s=time.monotonic(),
                        sent_s=time.time(),
                        position=(x, 2.5, 1.0),
                        connected=False,
                        source=source,
                    )
                )
            )
            sent += 1
            await asyncio.sleep(0.002)
    finally:
        sub.undeclare()
        pub.undeclare()
        await asyncio.to_thread(s.close)
    return sent


@pytest.mark.heavy
@pytest.mark.parametrize("attack", ["naive", "copycat"])
def test_false_vehicle_state_mid_flight_drops_nobody(attack: str) -> None:
    mission = load_mission(SHORT)
    keys = KeySpace.for_mission(mission.name)
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    box: dict = {}
    conflicts: list[str] = []

    async def main() -> dict:
        def on_status(st) -> None:
            if st.phase == Phase.GOALS and st.formation_error_m is not None and "go" not in box:
                box["go"] = asyncio.ensure_future(_false_states(endpoint, keys, "b", attack, 2.0))

        def on_event(event, vid, detail) -> None:
            conflicts.append(f"{event} {vid} {detail}")

        opts = ServiceOptions(
            bus=SessionOptions(listen=(endpoint,)),
            on_status=on_status,
            on_event=on_event,
            on_supervisor=lambda sup: box.setdefault("sup", sup),
        )
        s = (await asyncio.wait_for(run_service(mission, opts), 180)).as_dict()
        box["sent"] = await box["go"]
        return s

    s = asyncio.run(main())
    dropped = box["sup"].handles["b"].states_dropped
    print(
        f"{attack}: {box['sent']} false states sent, dropped {dropped}; lost "
        f"{s['vehicles_lost']}; min separation {s['min_separation_m']} m"
    )
    assert box["sent"] > 100
    assert sum(dropped.values()) > 50  # seen and counted either way
    assert s["completed"] and s["safe"], s
    if attack == "naive":
        assert s["vehicles_lost"] == [], s
        assert not any("vehicle_lost" in c for c in conflicts), conflicts
    # The copycat (reads the bridge's stream, forges its name and next number, wins the race)
    # is detected but still believed: only access control stops it (test_bus_acl_rules).
