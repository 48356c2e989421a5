"""The operator's web view: a page that draws the swarm live (or a step log, replayed).

- :mod:`~gcs.web.model`: :class:`~gcs.web.model.ViewModel`, what the page shows, as JSON
  (a snapshot for a page that connects, then updates at ~10 Hz).
- :mod:`~gcs.web.bus_source`: feeds the model from the bus (a subscriber like ``gcs watch``),
  and sends the operator's goal and land requests as ``gcs goal`` / ``gcs land`` do.
- :mod:`~gcs.web.replay`: feeds the model from a step log (``--log``), with play, pause, speed
  and seek.
- :mod:`~gcs.web.server`: the aiohttp server: the page (``static/``, shipped in the package, no
  CDN) and the WebSocket ``/ws``.
- :mod:`~gcs.web.embed`: what ``gcs start`` serves (``--web``, ``--no-web``).

Positions are m world ENU throughout; times s. See docs/web.md.
"""
