"""trackenv: 3D multi-object cooperative tracking as a sequential-decision environment."""

import os as _os
import sys as _sys
import tempfile as _tempfile
from pathlib import Path as _Path


def _writable(folder) -> bool:
    """Whether ``folder`` can be created and written (numba's own test of a cache folder)."""
    try:
        _os.makedirs(folder, exist_ok=True)
        _tempfile.TemporaryFile(dir=folder).close()
        return True
    except OSError:
        return False


def _numba_cache_fallback() -> None:
    """Point ``NUMBA_CACHE_DIR`` at a private temporary folder when none of the places numba
    caches compiled code in (``NUMBA_CACHE_DIR``, the package's ``__pycache__``, the user cache
    under ``HOME``) is writable: numba's ``cache=True`` would otherwise fail at import."""
    user = _os.environ.get("XDG_CACHE_HOME") or _os.path.join(_os.path.expanduser("~"), ".cache")
    places = [_os.environ.get("NUMBA_CACHE_DIR"), _Path(__file__).parent / "__pycache__",
              _os.path.join(user, "numba")]
    if any(p and _writable(p) for p in places):
        return
    folder = _os.path.join(_tempfile.gettempdir(), f"trackenv-numba-{_os.getuid()}")
    if not _writable(folder):
        folder = _tempfile.mkdtemp(prefix="trackenv-numba-")
    _os.environ["NUMBA_CACHE_DIR"] = folder
    if "numba" in _sys.modules:  # numba read its config already
        _sys.modules["numba"].config.CACHE_DIR = folder


_numba_cache_fallback()

import trackenv.envs  # noqa: E402,F401  (registers the gymnasium ids; imports only gymnasium's registry)

__version__ = "0.1.0"
