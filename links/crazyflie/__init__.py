"""Crazyflie CRTP link over cflib: ``radio://`` (Crazyradio) and ``udp://`` (simulation).

:func:`register` adds both schemes to a :class:`~links.registry.LinkRegistry`; the factory takes
``(uri, targets, **options)`` with exactly one target (one Crazyflie per URI; several Crazyflies
on one Crazyradio are several URIs, cflib shares the dongle) and the options of
:class:`~links.crazyflie.options.CrazyflieLinkOptions` (plus ``clock``).

Modules: :mod:`~links.crazyflie.link` (connection, cflib threads -> event loop, loss watchdog),
:mod:`~links.crazyflie.vehicle` (the ``VehicleHandle``: modes and commands),
:mod:`~links.crazyflie.keepalive` (feeds the firmware's set point watchdog),
:mod:`~links.crazyflie.telemetry` (log block and decoding), :mod:`~links.crazyflie.frames`
(Crazyflie world frame <-> ENU), :mod:`~links.crazyflie.drivers` (cflib driver set-up, and what
we found in cflib's UDP driver).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

from links.base import LinkTarget
from links.crazyflie.link import CrazyflieLink
from links.crazyflie.options import CrazyflieLinkOptions
from links.registry import LinkRegistry, schemes_of

__all__ = ["SCHEMES", "CrazyflieLink", "CrazyflieLinkOptions", "open_crazyflie", "register"]

SCHEMES = schemes_of("links.crazyflie")  # radio, udp


def open_crazyflie(uri: str, targets: Sequence[LinkTarget], **options: object) -> CrazyflieLink:
    """Registry factory: a (not yet started) link to the one Crazyflie at ``uri``.

    ``clock`` (optional): a :class:`links.clock.Clock`, or a callable returning monotonic
    seconds, that stamps receive times and drives the loss timeout.
    """
    if len(targets) != 1:
        raise ValueError(
            f"a Crazyflie link serves exactly one vehicle per URI, got {len(targets)} targets "
            f"for {uri!r} (open one link per radio address)"
        )
    clock = _monotonic_seconds(options.pop("clock", None))
    opts = CrazyflieLinkOptions.from_options(options)
    if clock is None:
        return CrazyflieLink(uri, targets[0], opts)
    return CrazyflieLink(uri, targets[0], opts, clock=clock)


def _monotonic_seconds(clock: object) -> Callable[[], float] | None:
    """The ``clock`` option as a function returning seconds (a Clock's ``now``)."""
    if clock is None:
        return None
    now = getattr(clock, "now", clock)
    if not callable(now):
        raise ValueError(
            f"option clock: expected a links.clock.Clock or a callable returning seconds, "
            f"got {clock!r}"
        )
    return now  # type: ignore[no-any-return]


def register(reg: LinkRegistry) -> None:
    """Register ``radio://`` and ``udp://``."""
    reg.register(SCHEMES, open_crazyflie)
