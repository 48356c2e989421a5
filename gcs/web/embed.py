"""The web view inside ``gcs start``: options, the address parser, and the context manager
:func:`serve_live` that :func:`gcs.app.service.run_service` enters once its bus is up.

In ``gcs start`` the page reads and acts with the service's own bus session (so it works with
the bus inside the process too); ``gcs web`` is the same page as a separate bus client.
"""

from __future__ import annotations

import contextlib
import logging
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass

import zenoh

from gcs.bus.keys import KeySpace
from gcs.bus.mission_info import MissionInfo
from gcs.web.bus_source import BusSource
from gcs.web.model import ViewModel
from gcs.web.server import WebAddressInUse, WebServer

__all__ = ["DEFAULT_HOST", "DEFAULT_PORT", "WebOptions", "parse_address", "serve_live"]

log = logging.getLogger(__name__)

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8765


@dataclass(frozen=True)
class WebOptions:
    """Where and how ``gcs start`` serves the page.

    ``optional``: the address is the default nobody asked for: if it is taken, say so through
    ``on_notice`` and fly without the page (an address asked for raises
    :class:`~gcs.web.server.WebAddressInUse`). ``read_only``: no goal or land button.
    ``on_ready`` gets the page's URL once it is served.
    """

    host: str = DEFAULT_HOST
    port: int = DEFAULT_PORT
    optional: bool = False
    read_only: bool = False
    sender: str = "web"
    on_ready: Callable[[str], None] | None = None


def parse_address(text: str) -> tuple[str, int]:
    """``HOST:PORT`` (``[::1]:PORT`` for IPv6; ``:PORT`` is loopback) as (host, port);
    raises ValueError saying what is expected."""
    host, sep, port = text.strip().rpartition(":")
    if not sep or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise ValueError(f"{text!r}: expected HOST:PORT, e.g. 127.0.0.1:8765 (port 0-65535)")
    host = host.strip("[]") or DEFAULT_HOST
    return host, int(port)


@contextlib.asynccontextmanager
async def serve_live(
    options: WebOptions,
    session: zenoh.Session,
    keys: KeySpace,
    *,
    mission_info: MissionInfo | None = None,
    loss_timeout_s: float = 1.0,
    on_notice: Callable[[str], None] | None = None,
) -> AsyncIterator[WebServer | None]:
    """Serve the live page for ``keys`` from ``session`` while the block runs; yields the
    server, or None when the optional default address was taken (said through ``on_notice``).
    """
    model = ViewModel("live", read_only=options.read_only)
    source = BusSource(model, keys, session=session, mission_info=mission_info,
                       sender=options.sender, read_only=options.read_only,
                       loss_timeout_s=loss_timeout_s)
    server = WebServer(source, host=options.host, port=options.port)
    try:
        url = await server.start()
    except WebAddressInUse as exc:
        if not options.optional:
            raise
        line = f"{exc}: flying without the web view (another address: --web HOST:PORT)"
        (on_notice or log.warning)(line)
        yield None
        return
    if options.on_ready is not None:
        options.on_ready(url)
    try:
        yield server
    finally:
        await server.close()
