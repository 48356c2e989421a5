"""The zenoh bus between the planner (``gcs``) and the links (``links``).

Modules: :mod:`~gcs.bus.keys` (key space), :mod:`~gcs.bus.schema` (payloads, and their mapping
from and to the in-process types), :mod:`~gcs.bus.session` (opening sessions, QoS),
:mod:`~gcs.bus.handoff` (zenoh threads to asyncio), :mod:`~gcs.bus.link_bridge` (link side),
:mod:`~gcs.bus.remote` and :mod:`~gcs.bus.planner_side` (planner side), :mod:`~gcs.bus.clients`
and :mod:`~gcs.bus.watch` (CLI clients), :mod:`~gcs.bus.demo_link` (a stand-alone link process
for demos).

What crosses the bus is said in the in-process vocabulary on both sides: vehicles as
:mod:`links.base` (``VehicleHandle``, ``VehicleTelemetry``, ``LinkEvent``), the mission as
:mod:`gcs.mission.status` (``MissionStatus``, ``MissionEvent``). The bus imports nothing else of
``gcs``: not the formation maths, the flight code, the entry points or the CLI. See docs/bus.md.
"""
