"""``P/goal`` on a real zenoh bus (127.0.0.1): a goal query is answered accepted or refused with
the planner's reason; garbage gets an error reply; a put is decided the same way, unanswered."""

from __future__ import annotations

import asyncio

import pytest
import zenoh

from gcs.bus.clients import GoalUnanswered, NoListener, send_goal, submit_goal
from gcs.bus.keys import KeySpace
from gcs.bus.planner_side import PlannerBus
from gcs.bus.schema import Goal
from gcs.bus.session import SessionOptions, build_config
from tests.support.aio import run
from tests.support.bus import listening_session, wait_until

pytestmark = pytest.mark.timeout(120)

KEYS = KeySpace.for_mission("goals")


def test_goal_queries_are_answered_with_the_planners_decision() -> None:
    async def main() -> None:
        planner_s, ep = listening_session()
        client = SessionOptions(connect=(ep,))
        decided: list[Goal] = []

        async def on_goal(g: Goal) -> None:  # an asyncio callback: the answer waits for it
            await asyncio.sleep(0)
            decided.append(g)
            if g.position[2] <= 0.0:
                raise ValueError(f"goal {list(g.position)} is on the floor")

        try:
            async with PlannerBus(
                planner_s, KEYS, ["v1"], on_goal=on_goal, on_land=lambda _r: None
            ) as planner:
                yes = await submit_goal(client, KEYS, 1.0, 2.0, 1.0, sender="alice@ops")
                assert yes.accepted and yes.reason == "" and yes.source == "alice@ops"
                assert yes.position == (1.0, 2.0, 1.0) and yes.received_s > 0
                no = await submit_goal(client, KEYS, 1.0, 2.0, 0.0, sender="bob")
                assert not no.accepted and no.reason == "goal [1.0, 2.0, 0.0] is on the floor"
                assert [g.source for g in decided] == ["alice@ops", "bob"]
                assert (planner.goals.answered, planner.goals.refused) == (2, 1)

                # Not a goal: an error reply naming the problem, counted as a drop.
                with pytest.raises(GoalUnanswered, match="not a goal"):
                    await _raw_query(ep, b'{"v": 1, "type": "goal", "position": [1, 2]}')
                assert planner.goals.counters.dropped_total == 1
                assert len(decided) == 2

                # The put of the bus's first version is decided the same way (no answer).
                await send_goal(client, KEYS, 3.0, 3.0, 0.0, source="carol")
                await wait_until(lambda: len(decided) == 3)
                assert planner.goals.refused == 2
        finally:
            planner_s.close()

    run(main())


async def _raw_query(endpoint: str, payload: bytes) -> None:
    """Query ``P/goal`` with ``payload`` as it is; raises what submit_goal would."""
    s = zenoh.open(_client_config(endpoint))
    try:
        replies = await asyncio.to_thread(
            lambda: list(s.get(KEYS.goal, payload=payload, timeout=10.0))
        )
    finally:
        s.close()
    errors = [r.err.payload.to_string() for r in replies if r.err is not None]
    if errors:
        raise GoalUnanswered("; ".join(errors))


def _client_config(endpoint: str) -> zenoh.Config:
    return build_config(SessionOptions(connect=(endpoint,), mode="client"))


def test_no_planner_is_a_one_line_error_naming_the_key() -> None:
    async def main() -> None:
        lonely, ep = listening_session()
        try:
            with pytest.raises(NoListener, match="no planner answers on swarm/goals/goal"):
                await submit_goal(SessionOptions(connect=(ep,)), KEYS, 1.0, 1.0, 1.0, timeout_s=0.5)
        finally:
            lonely.close()

    run(main())
