"""MAVLink link: PX4 and ArduPilot vehicles over UDP, TCP or serial.

pymavlink serves as the codec only (the ``ardupilotmega`` v2.0 dialect's message classes, CRC
tables and ``pack``); framing, transports, routing and timers are ours, in asyncio. ``mavutil``
is never imported (it keeps global state and reads the dialect from the environment).

Modules, one job each:
    :mod:`.options`     URI and option parsing (frozen values).
    :mod:`.transports`  udpin / udpout / tcp / serial byte movers.
    :mod:`.framing`     frame finding, CRC check, garbage counting.
    :mod:`.messages`    payload decoders and the packer (pymavlink's tables).
    :mod:`.frames`      NED <-> ENU, the only place axes are swapped.
    :mod:`.autopilots`  PX4 and ArduPilot strategies (modes, take-off, offboard/guided).
    :mod:`.commands`    COMMAND_LONG with ack, retry and timeout.
    :mod:`.vehicle`     the VehicleHandle: telemetry, commands, set-point stream.
    :mod:`.link`        the Link: one reader, routing by system id, timers.
    :mod:`.tlog`        ``.tlog`` writer.

Signing: this link neither signs nor checks signatures (signed frames are accepted unchecked
and counted). pymavlink 2.4.50 records a frame's timestamp *before* verifying its signature;
whoever adds signing must verify first.
"""

from __future__ import annotations

from collections.abc import Sequence

from links.registry import LinkRegistry, LinkTarget

__all__ = ["open_mavlink_link", "register"]


def open_mavlink_link(uri: str, targets: Sequence[LinkTarget], **options: object):
    """Registry factory: ``(uri, targets, **options) -> MavlinkLink`` (not started).

    Options: see :class:`links.mavlink.options.MavlinkOptions` (``link_loss_timeout_s``,
    ``tlog``, ``control_rate_hz``, ``gcs_system_id``, ...). Unknown names raise ValueError.
    """
    from links.mavlink.link import MavlinkLink
    from links.mavlink.options import MavlinkOptions

    return MavlinkLink(uri, list(targets), MavlinkOptions.from_kwargs(options))


def register(reg: LinkRegistry) -> None:
    """Register ``udpin://``, ``udpout://``, ``tcp://`` and ``serial://``."""
    from links.mavlink.options import SCHEMES

    reg.register(SCHEMES, open_mavlink_link)
