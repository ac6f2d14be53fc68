"""The numba compilation notice of ``trackenv track``: said once on stderr when a trackenv kernel
compiles (a cold cache), not at all when the kernels load from the cache."""

from __future__ import annotations

import io
import os
import subprocess
import sys
from pathlib import Path

import numba
import numpy as np

from trackenv.commands.numba_notice import NOTICE, announce_compilation

REPO = Path(__file__).resolve().parents[1]
LINE = NOTICE.format(prog="trackenv track")


def _fresh_kernel(module: str):
    """An uncached jitted function whose module is ``module``: it compiles on every first call
    with a new signature (numba's real compile event)."""

    def kernel(x):
        return x + 1

    kernel.__module__ = module
    return numba.njit(kernel)


def test_the_notice_appears_once_for_trackenv_kernels_only():
    stream = io.StringIO()
    with announce_compilation("trackenv track", stream=stream) as notice:
        _fresh_kernel("some.other.package")(1)  # not trackenv's: no notice
        assert not notice.said and stream.getvalue() == ""
        first = _fresh_kernel("trackenv.some_module")
        first(1)
        first(1.5)  # a second signature: compiles again
        _fresh_kernel("trackenv.other")(np.zeros(2))
    assert notice.said and stream.getvalue() == LINE + "\n"
    _fresh_kernel("trackenv.after")(1)  # outside the block: nothing
    assert stream.getvalue() == LINE + "\n"


def _track(cache: Path, out: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache), "PYTHONPATH": str(REPO)}
    return subprocess.run([sys.executable, "-m", "trackenv", "track", "--out", str(out)],
                          env=env, capture_output=True, text=True, cwd=REPO, check=True)


def test_trackenv_track_announces_a_cold_cache_once_and_a_warm_one_never(tmp_path):
    cold = _track(tmp_path / "cache", tmp_path / "a")
    assert cold.stderr.count(LINE) == 1, cold.stderr
    warm = _track(tmp_path / "cache", tmp_path / "b")
    assert LINE not in warm.stderr, warm.stderr
    assert (tmp_path / "b").is_dir() and "AMOTA" in warm.stdout
