"""MAVLink 2 signing on a simulated vehicle: what it accepts, what it signs, SETUP_SIGNING.

A vehicle with a key accepts a frame from the ground only by the rules of
:class:`links.mavlink.signing.SigningState` (the link's own: unsigned refused but RADIO_STATUS,
the signature checked before the timestamp is believed, a replay window per (system, component,
link id) stream); what it sends is signed by pymavlink's own signer (``MAVLink.signing``), so the
link's verifier is tested against an independent implementation of the spec. Its outgoing
timestamps follow the wall clock and the newest timestamp it accepted, as the spec asks.

SETUP_SIGNING (message 256), as autopilots handle it: a vehicle without a key takes one from
whoever sends it (provisioning is done over a channel the user trusts); a vehicle with a key
takes a new one only in a frame signed with its current key (its verifier saw to that). A key of
all zeros turns signing off.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

from links.mavlink.signing import REFUSALS, SigningKey, SigningState

__all__ = ["SETUP_SIGNING", "SigningCounters", "VehicleSigning"]

SETUP_SIGNING = mavlink.MAVLINK_MSG_ID_SETUP_SIGNING


@dataclass
class SigningCounters:
    """What one vehicle's signing let in and kept out."""

    accepted: int = 0
    unsigned_refused: int = 0
    bad_signature: int = 0
    replayed: int = 0
    stale_timestamp: int = 0
    keys_installed: int = 0
    signing_disabled: int = 0

    def as_dict(self) -> dict[str, int]:
        return dict(vars(self))


class VehicleSigning:
    """One simulated vehicle's signing state (``key`` None: signing off, everything accepted).

    Args:
        key: the vehicle's key, or None.
        wall_clock: Unix time in seconds (the signing timestamps' source).
    """

    def __init__(self, key: SigningKey | None, wall_clock: Callable[[], float] = time.time):
        self._wall = wall_clock
        self.counters = SigningCounters()
        self.state: SigningState | None = None
        self.set_key(key)

    @property
    def key(self) -> SigningKey | None:
        return self.state.key if self.state is not None else None

    def set_key(self, key: SigningKey | None, timestamp: int = 0) -> None:
        """Use ``key`` from now on (None: signing off); streams start afresh."""
        self.state = (
            None if key is None else SigningState(key, wall_clock=self._wall, timestamp=timestamp)
        )

    def accept(self, msg: mavlink.MAVLink_message) -> bool:
        """Whether a decoded message from the ground may be acted on (counted either way)."""
        state = self.state
        if state is None:
            return True
        why = state.verify(
            bytes(msg.get_msgbuf()), msg.get_msgId(), msg.get_srcSystem(), msg.get_srcComponent()
        )
        if why is None:
            self.counters.accepted += 1
            return True
        if why in REFUSALS:
            setattr(self.counters, why, getattr(self.counters, why) + 1)
        return False

    def setup(self, msg: mavlink.MAVLink_message) -> None:
        """Handle an accepted SETUP_SIGNING addressed to this vehicle."""
        secret = bytes(msg.secret_key)
        if not any(secret):
            self.set_key(None)
            self.counters.signing_disabled += 1
            return
        self.set_key(SigningKey(secret, "SETUP_SIGNING"), int(msg.initial_timestamp))
        self.counters.keys_installed += 1

    def configure(self, mav: mavlink.MAVLink) -> None:
        """Make pymavlink's packer ``mav`` sign (or not) as this vehicle must, with a timestamp
        at least the vehicle's local one (call before every pack)."""
        state = self.state
        signing = mav.signing
        if state is None:
            signing.sign_outgoing = False
            signing.secret_key = None
            return
        if signing.secret_key != state.key.secret:
            signing.secret_key = state.key.secret
            signing.link_id = 0
        signing.sign_outgoing = True
        signing.timestamp = max(signing.timestamp, state.local_timestamp())
