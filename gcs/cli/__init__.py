"""The ``gcs`` command line.

:mod:`.main` builds the parser (with the live-service subcommands from
:mod:`.service_commands`) and dispatches; :mod:`.common` holds what every command shares (the
user-error exception, the exit codes). The code that runs a subcommand lives in
:mod:`.commands`, one module per subcommand family, imported only when one of its subcommands
runs. :mod:`.display` and :mod:`.report` are the terminal output and the figures.
"""
