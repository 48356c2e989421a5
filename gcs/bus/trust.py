"""Which vehicle states the planner believes: each vehicle's states are one stream, bound to the
link bridge that serves it (pure state; :class:`gcs.bus.remote.BusFleet` does the I/O).

A bridge numbers the states of each vehicle it serves (``seq``: 0, 1, 2, ... one per
publication) and labels them with its name (``source``). The planner binds a vehicle to the first
stream it hears and then believes only that stream's continuation:

- a state from **another source** is dropped (``foreign_source``): a second bridge claiming the
  vehicle, or a client publishing on its key;
- a state of the bound source whose ``seq`` does not move forward (``seq_replay``: a replay, a
  duplicate, or a second stream using the bridge's name), or jumps further ahead than any
  bridge could have published since the last one (``seq_jump``: more than
  ``max_state_rate_hz`` per second of arrival time), is dropped too;
- a stream that fell silent for the fleet's loss timeout (its vehicle is lost anyway), or whose
  vehicle's liveliness tokens all went away (the bridge closed or died), is unbound: the next
  state binds anew, so that a restarted or replacement bridge is believed.

A state on the vehicle's own key from the bridge whose batches carry the vehicle, behind the
newest state believed in both ``seq`` and stamp, is that bridge's JSON copy of a sample whose
batch the planner never judged (batches it could not keep up with are superseded): a
``late_copy``, ignored like a duplicate (not believed, not counted as a conflict, the stream
not contested). A state with an old ``seq`` but a newer stamp stays a ``seq_replay``.

A dropped state never becomes the vehicle's telemetry and so never makes it lost. A state that
says ``connected: false`` (the link's own view) after the stream said connected makes the vehicle
disconnected only once it has stood for ``disconnect_confirm_s`` with no state of the stream
contradicting it: the real bridge publishes nothing more after reporting a vehicle lost, while a
forged claim raced into the stream is contradicted by the bridge's next state. (The first state
of a binding is believed as it is: there is nothing yet for it to contradict.) While a stream
is **contested** (something was dropped in the last ``contest_window_s``), such claims are not
believed at all: the vehicle is then lost only by its own silence (the loss timeout) or its
tokens, which no other client can fake away. Conflicts are reported at most every
``report_every_s`` per vehicle.

This is detection and damage limitation, not authentication: a client that reads the stream can
still forge its name and numbers and race the bridge (its states are then the ones believed, and
the conflict is reported). Only the router's access control (docs/examples/zenoh/) stops a
client from publishing on a vehicle's key at all.
"""

from __future__ import annotations

import enum
import math
import threading
from collections.abc import Sequence
from dataclasses import dataclass, field

__all__ = ["Conflict", "StateStreams", "StateVerdict", "TrustSettings"]


class StateVerdict(str, enum.Enum):
    """What :meth:`StateStreams.judge` decided about one state; the drop reason otherwise."""

    ACCEPT = "accept"
    FOREIGN_SOURCE = "foreign_source"
    SEQ_REPLAY = "seq_replay"
    SEQ_JUMP = "seq_jump"
    # The very sample already believed, heard again on the other path (a bridge sends each
    # state in its batch and, at a lower rate, on the vehicle's own key): ignored, not counted.
    DUPLICATE = "duplicate"
    # An older sample of the bound stream on the copy path (see the module docstring):
    # ignored, not a conflict.
    LATE_COPY = "late_copy"


_RECENT = 32  # accepted samples remembered per vehicle to recognise duplicates


@dataclass(frozen=True)
class TrustSettings:
    """Args:
    max_state_rate_hz: fastest a bridge numbers one vehicle's states, Hz (bridges publish at
        most 50 Hz by default; this bounds a forged jump ahead, not the real rate).
    disconnect_confirm_s: how long a ``connected: false`` state must stand uncontradicted, s.
    contest_window_s: how long after a dropped state the stream counts as contested, s.
    report_every_s: shortest interval between two conflict reports of one vehicle, s.
    """

    max_state_rate_hz: float = 1000.0
    disconnect_confirm_s: float = 0.25
    contest_window_s: float = 5.0
    report_every_s: float = 1.0

    def __post_init__(self) -> None:
        for name in (
            "max_state_rate_hz",
            "disconnect_confirm_s",
            "contest_window_s",
            "report_every_s",
        ):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a positive number, got {v}")


@dataclass(frozen=True)
class Conflict:
    """A report due: ``dropped`` states since the last one, the newest ``reason`` and the
    ``source`` it came from, and the ``bound`` source believed."""

    vehicle_id: str
    reason: StateVerdict
    source: str
    bound: str
    dropped: int


@dataclass
class _Stream:
    source: str | None = None  # None: unbound
    seq: int = -1
    arrival_s: float = -math.inf  # local monotonic time of the newest accepted state
    stamp_s: float | None = None  # the newest accepted state's own stamp, s
    down_since_s: float | None = None  # the stream says disconnected since this arrival
    contested_until_s: float = -math.inf
    dropped: int = 0  # since the last report
    last_reason: StateVerdict = StateVerdict.ACCEPT
    last_source: str = ""
    reported_s: float = -math.inf
    total_dropped: dict[StateVerdict, int] = field(default_factory=dict)
    recent: dict[int, float] = field(default_factory=dict)  # seq -> stamp_s, accepted


class StateStreams:
    """The bound stream of every vehicle. Thread-safe (zenoh calls from several threads).

    Args:
        stale_after_s: silence after which a stream is unbound (the fleet's loss timeout), s.
        settings: the bounds above.
    """

    def __init__(self, stale_after_s: float, settings: TrustSettings | None = None) -> None:
        self.stale_after_s = stale_after_s
        self.settings = settings or TrustSettings()
        self._streams: dict[str, _Stream] = {}
        self._lock = threading.Lock()

    def judge(
        self,
        vehicle_id: str,
        source: str,
        seq: int,
        connected: bool,
        now_s: float,
        stamp_s: float | None = None,
        copy: bool = False,
    ) -> StateVerdict:
        """Accept or drop one state of ``vehicle_id`` arriving at ``now_s`` (monotonic, s).

        With ``stamp_s`` (the sample's own stamp), the exact sample of the bound stream that
        was already accepted (same source, ``seq`` and ``stamp_s``) is a
        :attr:`StateVerdict.DUPLICATE`: the caller ignores it. ``copy``: the state came on
        the vehicle's own key from the bridge whose batches carry it; one of the bound source
        behind the newest believed in ``seq`` and stamp is then a
        :attr:`StateVerdict.LATE_COPY`, ignored too. Anything else out of sequence is dropped
        and counted as before."""
        with self._lock:
            return self._judge(vehicle_id, source, seq, connected, now_s, stamp_s, copy)

    def judge_batch(
        self,
        vehicle_ids: Sequence[str],
        source: str,
        seqs: Sequence[int],
        connected: Sequence[bool],
        now_s: float,
        stamps: Sequence[float],
    ) -> tuple[list[StateVerdict], list[Conflict]]:
        """:meth:`judge` of every state of one batch from ``source`` (row by row, the same
        rules), then :meth:`report_due` of each vehicle whose state was not a duplicate; one
        lock for all. Returns the verdicts (in row order) and the reports due."""
        verdicts: list[StateVerdict] = []
        due: list[Conflict] = []
        dup = StateVerdict.DUPLICATE
        with self._lock:
            judge, streams = self._judge, self._streams
            for vid, seq, conn, stamp in zip(vehicle_ids, seqs, connected, stamps, strict=True):
                v = judge(vid, source, seq, conn, now_s, stamp)
                verdicts.append(v)
                if v is not dup and streams[vid].dropped:
                    c = self._report_due(vid, now_s)
                    if c is not None:
                        due.append(c)
        return verdicts, due

    def _judge(self, vehicle_id: str, source: str, seq: int, connected: bool, now_s: float,
               stamp_s: float | None, copy: bool = False) -> StateVerdict:
        st = self._streams.setdefault(vehicle_id, _Stream())
        if (stamp_s is not None and st.source == source
                and st.recent.get(seq) == stamp_s):
            return StateVerdict.DUPLICATE
        verdict = self._verdict(st, source, seq, now_s)
        if (copy and verdict is StateVerdict.SEQ_REPLAY and seq < st.seq
                and stamp_s is not None and st.stamp_s is not None and stamp_s <= st.stamp_s):
            return StateVerdict.LATE_COPY
        if verdict is StateVerdict.ACCEPT:
            fresh = st.source != source or now_s - st.arrival_s > self.stale_after_s
            if st.source != source:
                st.recent.clear()
            st.source, st.seq, st.arrival_s, st.stamp_s = source, seq, now_s, stamp_s
            if stamp_s is not None:
                st.recent[seq] = stamp_s
                if len(st.recent) > _RECENT:
                    del st.recent[next(iter(st.recent))]
            if connected:
                st.down_since_s = None
            elif fresh:
                # The first state of a binding: nothing for it to contradict, so believed
                # at once (e.g. a vehicle heard again before its link calls it back).
                st.down_since_s = -math.inf
            elif st.down_since_s is None:
                st.down_since_s = now_s
            return verdict
        st.dropped += 1
        st.total_dropped[verdict] = st.total_dropped.get(verdict, 0) + 1
        st.last_reason, st.last_source = verdict, source
        st.contested_until_s = now_s + self.settings.contest_window_s
        return verdict

    def _verdict(self, st: _Stream, source: str, seq: int, now_s: float) -> StateVerdict:
        elapsed = now_s - st.arrival_s
        if st.source is None or elapsed > self.stale_after_s:
            return StateVerdict.ACCEPT  # (re)bind
        if source != st.source:
            return StateVerdict.FOREIGN_SOURCE
        if seq <= st.seq:
            return StateVerdict.SEQ_REPLAY
        if seq - st.seq > 1 + self.settings.max_state_rate_hz * max(elapsed, 0.0):
            return StateVerdict.SEQ_JUMP
        return StateVerdict.ACCEPT

    def unbind(self, vehicle_id: str) -> None:
        """The vehicle's last liveliness token went away: the next state binds anew."""
        with self._lock:
            st = self._streams.get(vehicle_id)
            if st is not None:
                st.source, st.seq, st.down_since_s, st.stamp_s = None, -1, None, None
                st.recent.clear()

    def bound_source(self, vehicle_id: str) -> str | None:
        with self._lock:
            st = self._streams.get(vehicle_id)
            return None if st is None else st.source

    def contested(self, vehicle_id: str, now_s: float) -> bool:
        with self._lock:
            st = self._streams.get(vehicle_id)
            return st is not None and now_s < st.contested_until_s

    def claims_down(self, vehicle_id: str, now_s: float) -> bool:
        """The bound stream says the link lost the vehicle, and that claim is believed."""
        with self._lock:
            st = self._streams.get(vehicle_id)
            if st is None or st.down_since_s is None or now_s < st.contested_until_s:
                return False
            return now_s - st.down_since_s >= self.settings.disconnect_confirm_s

    def dropped(self, vehicle_id: str) -> dict[str, int]:
        """Every state of ``vehicle_id`` dropped so far, by reason."""
        with self._lock:
            st = self._streams.get(vehicle_id)
            return {} if st is None else {k.value: n for k, n in st.total_dropped.items()}

    def report_due(self, vehicle_id: str, now_s: float) -> Conflict | None:
        """A conflict report for ``vehicle_id`` if states were dropped since the last one and
        the last one is at least ``report_every_s`` old (it then counts as made)."""
        with self._lock:
            return self._report_due(vehicle_id, now_s)

    def _report_due(self, vehicle_id: str, now_s: float) -> Conflict | None:
        st = self._streams.get(vehicle_id)
        if st is None or st.dropped == 0:
            return None
        if now_s - st.reported_s < self.settings.report_every_s:
            return None
        c = Conflict(vehicle_id, st.last_reason, st.last_source, st.source or "", st.dropped)
        st.dropped, st.reported_s = 0, now_s
        return c
