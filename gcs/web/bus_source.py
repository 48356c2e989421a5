"""The live source: the bus, read as ``gcs watch`` reads it, acted on as ``gcs goal`` /
``gcs land`` act.

Subscriptions and decoding are :func:`gcs.bus.watch.subscribe`'s (states, status, events,
liveliness tokens, into a :class:`~gcs.bus.watch.WatchModel`); the mission's geometry comes from
``P/mission/query`` (:func:`gcs.bus.mission_info.query_mission_info`, asked again every
``info_retry_s`` until a planner answers) unless it was given. A goal is a query on ``P/goal``
(:func:`gcs.bus.clients.submit_goal`: the planner checks it and answers accepted or refused),
a land request a put on ``P/land`` (:func:`gcs.bus.clients.request_land`): both with this
source's session, so the bus's access control applies to what the page sends.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import time
from collections.abc import Callable
from typing import Any

import pydantic
import zenoh

from gcs.bus.clients import GoalUnanswered, NoListener, request_land, submit_goal
from gcs.bus.keys import KeySpace
from gcs.bus.mission_info import MissionInfo, MissionInfoUnavailable, query_mission_info
from gcs.bus.schema import BusEvent, SwarmStatus
from gcs.bus.session import SessionOptions, Undeclarable, open_session_async, undeclare
from gcs.bus.state_row import StateView
from gcs.bus.watch import WatchModel, subscribe
from gcs.mission.status import LARGE_SWARM_STATUS_N, LARGE_SWARM_STATUS_PERIOD_S, MissionStatus
from gcs.web.model import ViewModel, round_vectors
from gcs.web.source import ActionRefused, Source

__all__ = ["BusSource"]

log = logging.getLogger(__name__)


class BusSource(Source):
    """Feeds ``model`` from the bus of ``keys``.

    Args:
        session: an open session (used, left open), or None to open one from ``options``.
        mission_info: the geometry, if known (``gcs start`` knows it); else queried.
        sender: the name goals are sent as (``gcs goal --sender``).
        read_only: refuse goals and land requests (the page hides the buttons).
        loss_timeout_s: a vehicle unheard this long (s) shows as lost.
        monotonic: the clock of ages and of the page's time axis, s.
    """

    def __init__(
        self,
        model: ViewModel,
        keys: KeySpace,
        *,
        session: zenoh.Session | None = None,
        options: SessionOptions | None = None,
        mission_info: MissionInfo | None = None,
        sender: str = "web",
        read_only: bool = False,
        loss_timeout_s: float = 1.0,
        goal_timeout_s: float = 5.0,
        info_retry_s: float = 2.0,
        monotonic: Callable[[], float] = time.monotonic,
    ) -> None:
        super().__init__(model)
        self.keys = keys
        self.session = session
        self.options = options or SessionOptions()
        self._own = session is None
        self.sender = sender[:64]
        self.read_only = read_only
        model.read_only = read_only
        self.goal_timeout_s = goal_timeout_s
        self.info_retry_s = info_retry_s
        self.monotonic = monotonic
        self.watch = WatchModel(keys, monotonic=monotonic, loss_timeout_s=loss_timeout_s)
        self._entities: list[Undeclarable] = []
        self._info_task: asyncio.Task[None] | None = None
        self._t0 = monotonic()
        self._status_seen: MissionStatus | None = None
        self._shown: dict[str, StateView | None] = {}  # vehicle -> the state its row shows
        self._rows_at = -math.inf  # when the rows were last refreshed, s (monotonic)
        if mission_info is not None:
            model.set_mission(mission_info.model_dump(mode="json"))

    async def start(self) -> None:
        if self.session is None:
            self.session = await open_session_async(self.options)
        self._entities = subscribe(self.session, self.watch, on_event=self._on_event)
        if self.model.mission is None:
            self._info_task = asyncio.ensure_future(self._fetch_info())

    async def close(self) -> None:
        if self._info_task is not None:
            self._info_task.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await self._info_task
        for e in self._entities:
            undeclare(e)
        self._entities = []
        if self._own and self.session is not None:
            await asyncio.to_thread(self.session.close)
            self.session = None

    async def _fetch_info(self) -> None:
        while self.model.mission is None and self.session is not None:
            try:
                info = await query_mission_info(None, self.keys, session=self.session,
                                                timeout_s=self.info_retry_s)
            except MissionInfoUnavailable as e:
                log.debug("mission info: %s", e)
                await asyncio.sleep(self.info_retry_s)
                continue
            self.model.set_mission(info.model_dump(mode="json"))

    def _on_event(self, ev: BusEvent) -> None:
        detail = ev.detail + (f" ({ev.source})" if ev.source else "")
        self.model.add_event(ev.event.value, ev.vehicle_id, detail)

    # ---- the model, brought up to date --------------------------------------------------------
    def tick(self) -> None:
        m, w = self.model, self.watch
        now = self.monotonic()
        m.t = now - self._t0
        ids = set(w.states) | set(w.alive)
        if m.mission is not None:
            ids |= set(m.mission.get("vehicle_ids", ()))
        # A large swarm's rows are refreshed as often as the planner sends its status, not at
        # every tick: a thousand rows are milliseconds of Python on the planner's host.
        if len(ids) < LARGE_SWARM_STATUS_N or now - self._rows_at >= LARGE_SWARM_STATUS_PERIOD_S:
            self._rows_at = now
            self._refresh_rows(ids, now)
        st = w.status
        if st is not None and st is not self._status_seen:
            self._status_seen = st
            try:
                m.set_status(SwarmStatus.from_status(st, time.time()).model_dump(mode="json"))
            except pydantic.ValidationError as e:  # a status the wire could not carry
                log.debug("status not shown: %s", e)
        if st is not None:
            m.add_metrics(m.t, st.min_separation_m, st.obstacle_distance_m, st.wall_distance_m)

    def _refresh_rows(self, ids: set[str], now: float) -> None:
        """Every vehicle's row; a vehicle with no new state keeps its row but for its link
        state and age."""
        m, w, shown = self.model, self.watch, self._shown
        changed: list[tuple[str, StateView]] = []
        for vid in ids:
            s = w.states.get(vid)
            if s is None:
                if vid not in shown:
                    shown[vid] = None
                    m.set_vehicle({"id": vid, "ok": False, "position": None, "velocity": None})
            elif shown.get(vid) is s:  # no new state since the last refresh: its row stands
                m.refresh_vehicle(vid, w.vehicle_ok(vid), round(now - w.received_s[vid], 2))
            else:
                shown[vid] = s
                changed.append((vid, s))
        positions = round_vectors([s.position for _, s in changed])
        velocities = round_vectors([s.velocity for _, s in changed])
        for (vid, s), p, v in zip(changed, positions, velocities, strict=True):
            m.set_vehicle({
                "id": vid,
                "ok": w.vehicle_ok(vid),
                "position": p,
                "velocity": v,
                "mode": s.mode,
                "armed": s.armed,
                "landed": s.landed.value,
                "battery_v": s.battery_v,
                "battery_remaining": s.battery_remaining,
                "link_quality": s.link_quality,
                "autopilot": s.autopilot,
                "age_s": round(now - w.received_s[vid], 2),
            }, rounded=True)
            m.add_path_point(vid, p, rounded=True)

    # ---- the operator's actions ---------------------------------------------------------------
    def _check_writable(self) -> zenoh.Session:
        if self.read_only:
            raise ActionRefused("this web view is read-only (--read-only)")
        if self.session is None:
            raise ActionRefused("the bus session is not open")
        return self.session

    async def goal(self, x: float, y: float, z: float) -> dict[str, Any]:
        session = self._check_writable()
        try:
            reply = await submit_goal(self.options, self.keys, x, y, z, sender=self.sender,
                                      timeout_s=self.goal_timeout_s, session=session)
        except pydantic.ValidationError:
            raise ActionRefused(f"goal [{x:g}, {y:g}, {z:g}] is not a valid position") from None
        except (NoListener, GoalUnanswered) as e:
            raise ActionRefused(str(e)) from None
        return {"accepted": reply.accepted, "reason": reply.reason,
                "position": list(reply.position), "source": reply.source}

    async def land(self) -> dict[str, Any]:
        session = self._check_writable()
        try:
            await request_land(self.options, self.keys, reason="operator request (web view)",
                               source=self.sender, session=session)
        except NoListener as e:
            raise ActionRefused(str(e)) from None
        return {"ok": True, "detail": f"land request sent on {self.keys.land}"}
