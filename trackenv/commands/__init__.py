"""Sub-commands of the ``trackenv`` CLI (see :mod:`trackenv.cli`)."""
