"""trackenv: 3D multi-object cooperative tracking as a sequential-decision environment."""

import trackenv.envs  # noqa: F401  (registers the gymnasium ids; imports only gymnasium's registry)

__version__ = "0.1.0"
