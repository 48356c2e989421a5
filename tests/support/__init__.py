"""Helpers shared by the tests and the benches (``bench/`` imports them too).

- :mod:`tests.support.aio`: running a coroutine with a safety-net timeout, waiting on a
  condition (real time or a :class:`links.clock.ManualClock`).
- :mod:`tests.support.net`: free loopback ports.
- :mod:`tests.support.bus`: real zenoh sessions on 127.0.0.1.
- :mod:`tests.support.flights`: set-point histories for estimator tests and benches.
"""
