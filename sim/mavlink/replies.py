"""What a simulated PX4 vehicle sends back: lists of MAVLink messages, and STATUSTEXT.

A leaf module: the vehicle's commander (:mod:`.vehicle`) and its message and command handlers
(:mod:`.commands`) both build replies with these, without importing each other.
"""

from __future__ import annotations

from pymavlink.dialects.v20 import common as mavlink

__all__ = ["Out", "Result", "statustext"]

M = mavlink
Out = list[M.MAVLink_message]
Result = tuple[int, Out]  # MAV_RESULT and the messages to send before the COMMAND_ACK
STATUSTEXT_MAX = 50  # characters in one STATUSTEXT chunk


def statustext(severity: int, text: str) -> M.MAVLink_statustext_message:
    """STATUSTEXT (at most 50 characters, as one chunk)."""
    return M.MAVLink_statustext_message(
        severity, text.encode("ascii", "replace")[:STATUSTEXT_MAX], 0, 0
    )
