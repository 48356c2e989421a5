"""cflib's link drivers, initialised once per process.

What we found in cflib 0.1.34 (``cflib/crtp/__init__.py``, ``udpdriver.py``), and what the link
does about it (cflib itself is never modified):

- ``cflib.crtp.init_drivers()`` always adds the UDP driver (no ``enable_debug_driver``-style flag
  is needed; that flag only logs "no longer supported"). It *appends* to a module-level driver
  list on every call, so we call it only when that list is empty.
- The UDP driver: one datagram per CRTP packet (header byte + payload, no checksum, no connect
  handshake); ``scan_interface`` probes 127.0.0.1 (``SCAN_ADDRESS``) ports 19850..19859 with one
  null byte ``0xFF``, 0.1 s each.
- It sets ``needs_resending = False``: cflib never re-sends a TOC or parameter request over UDP, so
  one lost datagram stalls a connection for ever (there is no timeout in cflib) -> the link puts a
  timeout around connecting.
- It never notices a peer that falls silent (only ICMP "port unreachable" raises a link error) ->
  the link runs its own loss watchdog on received packets.
- ``Crazyflie.close_link`` joins its packet-handler thread, which waits up to 1 s in the driver's
  queue once packets stop -> :func:`close_link_quickly` wakes it with empty queue items.
- During ``close_link``, cflib's latency-ping thread may still send on the closing socket; the
  driver's error callback then makes that thread join itself (RuntimeError in a cflib thread) ->
  :func:`close_link_quickly` stops the ping thread first.

None of these needed a replacement driver class.

Two of cflib's log records are noise for our users (:func:`quiet_cflib_logs`): "Could not save
cache, no writable directory", a warning per TOC and vehicle (14 for 7 Crazyflies) when no TOC
cache folder is configured, which is our default (``toc_cache_dir=None``: no cache); and "Couldn't
load link driver: ... Traceback ...", an error with a whole traceback when a link cannot open
(no Crazyradio), and "Got link error callback [... Traceback ...]", which the link reports
itself as one line (:class:`~links.crazyflie.link.ConnectFailed`, or a ``VEHICLE_LOST`` event).
"""

from __future__ import annotations

import logging
import queue
import threading

import cflib.crtp
from cflib.crazyflie import Crazyflie

__all__ = ["close_link_quickly", "driver_inbox", "ensure_drivers", "quiet_cflib_logs"]

_lock = threading.Lock()

# cflib logger -> the start of the messages of it that the link reports itself or that mean
# nothing for a run without a TOC cache (see the module docstring).
_NOISE: dict[str, tuple[str, ...]] = {
    "cflib.crazyflie.toccache": ("Could not save cache, no writable directory",),
    # Both with a traceback; the link reports them as one line (connection failed or lost).
    "cflib.crazyflie": ("Couldn't load link driver", "Got link error callback"),
}


class _DropNoise(logging.Filter):
    """Drops the records of one cflib logger whose message starts with one of ``prefixes``."""

    def __init__(self, prefixes: tuple[str, ...]) -> None:
        super().__init__()
        self.prefixes = prefixes

    def filter(self, record: logging.LogRecord) -> bool:
        return not str(record.msg).startswith(self.prefixes)


def quiet_cflib_logs() -> None:
    """Add the filters of :data:`_NOISE` to cflib's loggers, once per process (idempotent)."""
    for name, prefix in _NOISE.items():
        logger = logging.getLogger(name)
        if not any(isinstance(f, _DropNoise) for f in logger.filters):
            logger.addFilter(_DropNoise(prefix))


def ensure_drivers() -> None:
    """Initialise cflib's drivers (radio, USB, UDP, ...) unless something already did, and
    quiet cflib's noise (:func:`quiet_cflib_logs`)."""
    with _lock:
        quiet_cflib_logs()
        if not cflib.crtp.CLASSES:
            cflib.crtp.init_drivers()


def driver_inbox(cf: Crazyflie) -> queue.Queue[object] | None:
    """The open driver's receive queue (keep it: cflib drops the driver on a link error)."""
    inbox = getattr(cf.link, "in_queue", None)
    return inbox if isinstance(inbox, queue.Queue) else None


def close_link_quickly(cf: Crazyflie, inbox: queue.Queue[object] | None = None) -> None:
    """``cf.close_link()`` without its races and its 1 s wait (blocking; run it on a worker).

    The packet handler blocks in the driver's ``in_queue.get(timeout=1)``; ``None`` items make
    it loop, notice that the link is gone and exit. ``inbox`` is that queue as
    :func:`driver_inbox` saw it (the current driver's by default); without one, cflib closes
    the slow way.
    """
    cf.link_statistics.stop()
    if inbox is None:
        inbox = driver_inbox(cf)
    done = threading.Event()

    def nudge(q: queue.Queue[object]) -> None:
        while not done.wait(0.01):
            q.put(None)

    nudger = threading.Thread(target=nudge, args=(inbox,), name="cf-close-nudge", daemon=True)
    if inbox is not None:
        nudger.start()
    try:
        cf.close_link()
    finally:
        done.set()
        if nudger.is_alive():
            nudger.join(1.0)
