"""What runs a ``gcs`` subcommand: one module per subcommand family.

Each module imports its dependencies at its top, and :mod:`gcs.cli.main` and
:mod:`gcs.cli.service_commands` import a module only when one of its subcommands runs, so that
each subcommand pays only for its own dependencies and ``gcs --help`` for none of them:

- :mod:`.formation`: ``gcs formation`` (numpy).
- :mod:`.fast_time`: ``gcs simulate`` (the fast-time simulator: numpy, scipy, pydantic, rich).
- :mod:`.figures`: ``gcs report`` (matplotlib).
- :mod:`.service`: ``gcs start`` and ``gcs link`` (the links and their protocol stacks, zenoh).
- :mod:`.simulator`: ``gcs sim`` (the simulated PX4 vehicles: pymavlink, scipy).
- :mod:`.bus_clients`: ``gcs watch``, ``goal``, ``land``, ``status`` (zenoh, the mission).
- :mod:`.mission_schema`: ``gcs mission schema`` and ``gcs mission check`` (the mission).
- :mod:`.web`: ``gcs web`` and ``gcs replay`` (the web view: aiohttp, zenoh), and the web
  options of ``gcs start``.

:mod:`.missions` (the mission file a command names) and :mod:`.live` (what the commands on the
bus share) are their helpers.
"""
