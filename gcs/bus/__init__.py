"""The zenoh bus between the planner (``gcs``) and the links (``links``).

Modules: :mod:`~gcs.bus.keys` (key space), :mod:`~gcs.bus.schema` (payloads),
:mod:`~gcs.bus.session` (opening sessions, QoS), :mod:`~gcs.bus.handoff` (zenoh threads to
asyncio), :mod:`~gcs.bus.link_bridge` (link side), :mod:`~gcs.bus.remote` and
:mod:`~gcs.bus.planner_side` (planner side), :mod:`~gcs.bus.clients` and :mod:`~gcs.bus.watch`
(CLI clients), :mod:`~links.memory` (an in-memory link for tests, benches and demos).
See docs/bus.md.
"""
