"""``gcs watch``: every vehicle's state and the mission's status, read from the bus.

:class:`WatchModel` holds what has been seen (newest state per vehicle, newest status as a
:class:`~gcs.mission.status.MissionStatus`, recent events, which bridges are alive) and renders
it either as a rich table (terminal) or as plain lines (pipes, logs, tests). :func:`watch` wires
it to a session.
"""

from __future__ import annotations

import asyncio
import logging
import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import TextIO

import zenoh
from rich.console import Console, Group, RenderableType
from rich.live import Live
from rich.table import Table
from rich.text import Text

from gcs.bus.batch_columns import TableCache, decode_state_columns
from gcs.bus.handoff import BusCounters, Inbox, LatestSlots, LoopHandoff, RateLimitedLog
from gcs.bus.keys import KeySpace
from gcs.bus.schema import BusEvent, PayloadError, ShardInfo, SwarmStatus, VehicleState
from gcs.bus.session import SessionOptions, Undeclarable, open_session_async, undeclare
from gcs.bus.state_row import StateRow, StateView
from gcs.mission.status import MissionStatus

__all__ = ["WatchModel", "subscribe", "watch"]

log = logging.getLogger(__name__)


def _vec(v: tuple[float, float, float] | None, fmt: str = "{:.2f}") -> str:
    return "-" if v is None else "(" + ",".join(fmt.format(x) for x in v) + ")"


def _opt(v: float | None, fmt: str) -> str:
    return "-" if v is None else fmt.format(v)


class WatchModel:
    """What the watcher knows. Updated on the loop; rendered on demand."""

    def __init__(
        self,
        keys: KeySpace,
        *,
        monotonic: Callable[[], float] = time.monotonic,
        loss_timeout_s: float = 1.0,
        max_events: int = 10,
    ) -> None:
        self.keys = keys
        self.monotonic = monotonic
        self.loss_timeout_s = loss_timeout_s
        # The newest state per vehicle: a batch's row (StateRow) or a state on its own key.
        self.states: dict[str, StateView] = {}
        self.received_s: dict[str, float] = {}
        self.alive: dict[str, bool] = {}
        self.links: set[str] = set()
        self.status: MissionStatus | None = None
        # link name -> the planner's view of that link process (SwarmStatus.shards)
        self.shards: dict[str, ShardInfo] = {}
        self.events: deque[BusEvent] = deque(maxlen=max_events)
        self.counters = BusCounters()
        self.dirty: set[str] = set()
        self.status_dirty = False

    # updates (loop thread)

    def on_state(self, vid: str, item: tuple[StateView, float]) -> None:
        old = self.states.get(vid)
        new = item[0]
        # The same bridge's state heard on both paths (batch, and the vehicle's own key at a
        # lower rate): an older one arriving late does not replace the newer.
        if old is not None and old.source == new.source and 0 <= old.seq - new.seq < 256:
            return
        self.states[vid], self.received_s[vid] = item
        self.dirty.add(vid)

    def on_status(self, _key: str, status: MissionStatus) -> None:
        self.status = status
        self.status_dirty = True

    def on_shards(self, shards: dict[str, ShardInfo]) -> None:
        self.shards = shards

    def on_event(self, ev: BusEvent) -> None:
        self.events.append(ev)

    def on_token(self, key: str, alive: bool) -> None:
        vid = self.keys.vehicle_id_of(key)
        if vid is not None:
            self.alive[vid] = alive
            self.dirty.add(vid)
            return
        name = self.keys.link_name_of(key)
        if name is not None:
            (self.links.add if alive else self.links.discard)(name)

    # rendering

    def vehicle_ok(self, vid: str) -> bool:
        s = self.states.get(vid)
        fresh = self.monotonic() - self.received_s.get(vid, float("-inf")) <= self.loss_timeout_s
        return bool(s is not None and s.connected and fresh and self.alive.get(vid, True))

    def vehicle_line(self, vid: str) -> str:
        s = self.states.get(vid)
        if s is None:
            return f"vehicle {vid} alive={self.alive.get(vid, False)} (no state yet)"
        age = self.monotonic() - self.received_s[vid]
        batt = _opt(s.battery_v, "{:.1f}V")
        if s.battery_remaining is not None:
            batt += f"/{s.battery_remaining * 100:.0f}%"
        return (
            f"vehicle {vid} {'OK' if self.vehicle_ok(vid) else 'LOST'} pos={_vec(s.position)} "
            f"vel={_vec(s.velocity)} batt={batt} armed={'yes' if s.armed else 'no'} "
            f"mode={s.mode} landed={s.landed.value} lq={s.link_quality:.2f} "
            f"ap={s.autopilot} seq={s.seq} age={age:.2f}s"
        )

    def status_line(self) -> str:
        st = self.status
        if st is None:
            return "status (none yet)"
        return (
            f"status mission={st.mission or '-'} phase={st.phase.value} goal={_vec(st.goal)} "
            f"goal_index={st.goal_index} "
            f"formation_error={_opt(st.formation_error_m, '{:.2f}m')} "
            f"min_separation={_opt(st.min_separation_m, '{:.2f}m')} "
            f"connected={len(st.connected)} lost={len(st.lost)}"
            + (f" detail={st.message}" if st.message else "")
        )

    @staticmethod
    def event_line(ev: BusEvent) -> str:
        return (
            f"event {ev.event.value} vehicle={ev.vehicle_id or '-'} source={ev.source or '-'}"
            + (f" detail={ev.detail}" if ev.detail else "")
        )

    def take_plain_lines(self) -> list[str]:
        """Lines for what changed since the last call (vehicles sorted by id, then status)."""
        lines = [self.vehicle_line(v) for v in sorted(self.dirty)]
        self.dirty.clear()
        if self.status_dirty:
            lines.append(self.status_line())
            self.status_dirty = False
        return lines

    def renderable(self) -> Group:
        bridges = ", ".join(sorted(self.links)) or "-"
        table = Table(title=f"{self.keys.prefix}  (bridges: {bridges})")
        for col in (
            "vehicle",
            "link",
            "position m ENU",
            "velocity m/s",
            "battery",
            "armed",
            "mode",
            "landed",
            "lq",
            "autopilot",
            "age s",
        ):
            table.add_column(col)
        now = self.monotonic()
        for vid in sorted(set(self.states) | set(self.alive)):
            s = self.states.get(vid)
            ok = self.vehicle_ok(vid)
            link = Text("OK", style="green") if ok else Text("LOST", style="bold red")
            if s is None:
                table.add_row(vid, link, *(["-"] * 9))
                continue
            batt = _opt(s.battery_v, "{:.1f} V")
            if s.battery_remaining is not None:
                batt += f" {s.battery_remaining * 100:.0f}%"
            table.add_row(
                vid,
                link,
                _vec(s.position),
                _vec(s.velocity),
                batt,
                "yes" if s.armed else "no",
                s.mode,
                s.landed.value,
                f"{s.link_quality:.2f}",
                s.autopilot,
                f"{now - self.received_s[vid]:.2f}",
            )
        parts: list[RenderableType] = [table, Text(self.status_line())]
        parts += [Text(self.event_line(e), style="yellow") for e in self.events]
        return Group(*parts)


def subscribe(
    session: zenoh.Session,
    m: WatchModel,
    *,
    on_event: Callable[[BusEvent], None] | None = None,
) -> list[Undeclarable]:
    """Feed ``m`` from ``session`` (states: every bridge's state batches and the vehicles' own
    keys; status, events, liveliness tokens of ``m.keys``),
    on the running loop; ``on_event`` is also called with each event, after ``m.on_event``.
    Returns the declared entities (undeclare them to stop). Bad payloads are counted in
    ``m.counters`` and dropped. Shared by ``gcs watch`` and the web view (:mod:`gcs.web`).
    """
    loop = asyncio.get_running_loop()
    keys = m.keys
    also = on_event  # the sample callback below takes the name
    rlog = RateLimitedLog(log)
    handoff = LoopHandoff(loop, m.counters)
    states_in = Inbox(VehicleState, m.counters, rlog, "watch")
    status_in = Inbox(SwarmStatus, m.counters, rlog, "watch")
    events_in = Inbox(BusEvent, m.counters, rlog, "watch")
    state_slots: LatestSlots[str, tuple[StateView, float]] = LatestSlots(handoff, m.on_state)
    tables, tables_lock = TableCache(), threading.Lock()  # (zenoh may call from two threads)
    status_slot: LatestSlots[str, MissionStatus] = LatestSlots(handoff, m.on_status)

    def emit_event(ev: BusEvent) -> None:
        m.on_event(ev)
        if also is not None:
            also(ev)

    def on_state(sample: zenoh.Sample) -> None:
        try:
            key = str(sample.key_expr)
            msg = states_in.decode(key, sample.payload.to_bytes())
            if msg is None:
                return
            if keys.vehicle_id_of(key) != msg.vehicle_id:
                states_in.reject(key, "vehicle_mismatch", f"payload names {msg.vehicle_id!r}")
                return
            state_slots.put(msg.vehicle_id, (msg, m.monotonic()))
        except Exception as e:
            m.counters.count_drop("internal")
            rlog.warning("watch-state", "watch: %r", e)

    def on_batch(sample: zenoh.Sample) -> None:
        try:
            key = str(sample.key_expr)
            m.counters.count_received()
            try:
                with tables_lock:
                    c = decode_state_columns(sample.payload.to_bytes(), tables)
            except PayloadError as e:
                states_in.reject(key, e.kind.value, str(e))
                return
            if keys.batch_link_of(key) != c.source:
                states_in.reject(key, "source_mismatch", f"batch names {c.source!r}")
                return
            now = m.monotonic()
            # Rows, not states: most are replaced by the next batch before anyone reads them.
            state_slots.put_many({vid: (StateRow(c, i), now) for i, vid in enumerate(c.ids)})
        except Exception as e:
            m.counters.count_drop("internal")
            rlog.warning("watch-batch", "watch: %r", e)

    def on_status(sample: zenoh.Sample) -> None:
        try:
            key = str(sample.key_expr)
            msg = status_in.decode(key, sample.payload.to_bytes())
            if msg is None:
                return
            try:
                status = msg.to_status()
            except PayloadError as e:  # a phase this reader does not know
                status_in.reject(key, e.kind.value, str(e))
                return
            status_slot.put("status", status)
            handoff.call(m.on_shards, dict(msg.shards))
        except Exception as e:
            m.counters.count_drop("internal")
            rlog.warning("watch-status", "watch: %r", e)

    def on_event(sample: zenoh.Sample) -> None:
        try:
            msg = events_in.decode(str(sample.key_expr), sample.payload.to_bytes())
            if msg is not None:
                handoff.call(emit_event, msg)
        except Exception as e:
            m.counters.count_drop("internal")
            rlog.warning("watch-event", "watch: %r", e)

    def on_token(sample: zenoh.Sample) -> None:
        handoff.call(m.on_token, str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT)

    entities: list[Undeclarable] = []
    try:
        entities.append(session.declare_subscriber(keys.all_states, on_state))
        entities.append(session.declare_subscriber(keys.all_state_batches, on_batch))
        entities.append(session.declare_subscriber(keys.status, on_status))
        entities.append(session.declare_subscriber(keys.events, on_event))
        lv = session.liveliness()
        entities.append(lv.declare_subscriber(keys.all_alive, on_token, history=True))
        entities.append(lv.declare_subscriber(keys.all_links, on_token, history=True))
    except BaseException:
        for e in entities:
            undeclare(e)
        raise
    return entities


async def watch(
    options: SessionOptions,
    keys: KeySpace,
    *,
    duration_s: float | None = None,
    plain: bool | None = None,
    out: TextIO | None = None,
    refresh_hz: float = 4.0,
    loss_timeout_s: float = 1.0,
    session: zenoh.Session | None = None,
    model: WatchModel | None = None,
) -> WatchModel:
    """Show the bus until ``duration_s`` (s) has passed, or until cancelled (Ctrl-C).

    ``plain`` (default: when ``out`` is not a terminal) prints changed vehicles and status as
    lines every refresh period and events as they arrive; otherwise a live rich table. A given
    ``session`` is used and left open; otherwise one is opened from ``options`` and closed.
    """
    out = out or sys.stdout
    if plain is None:
        plain = not (hasattr(out, "isatty") and out.isatty())
    loop = asyncio.get_running_loop()
    own = session is None
    if session is None:
        session = await open_session_async(options)
    m = model or WatchModel(keys, loss_timeout_s=loss_timeout_s)

    def emit_event(ev: BusEvent) -> None:
        if plain:
            print(m.event_line(ev), file=out, flush=True)

    entities: list[Undeclarable] = []
    try:
        entities = subscribe(session, m, on_event=emit_event)
        period = 1.0 / refresh_hz
        end = None if duration_s is None else loop.time() + duration_s
        if plain:
            while end is None or loop.time() < end:
                left = period if end is None else max(0.0, min(period, end - loop.time()))
                await asyncio.sleep(left)
                for line in m.take_plain_lines():
                    print(line, file=out, flush=True)
        else:
            console = Console(file=out)
            with Live(m.renderable(), console=console, refresh_per_second=refresh_hz) as live:
                try:
                    while end is None or loop.time() < end:
                        await asyncio.sleep(period)
                        live.update(m.renderable())
                finally:  # leave the newest picture on screen, also after Ctrl-C
                    live.update(m.renderable())
    finally:
        for e in entities:
            undeclare(e)
        if own:
            await asyncio.to_thread(session.close)
    return m
