"""Shared fixtures: the V2V4Real folder beside the repository (``../shared/data/v2v4real``)."""

from __future__ import annotations

from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
V2V4REAL = REPO.parent / "shared" / "data" / "v2v4real"
RAY_SESSION_VAR = "TRACKENV_TEST_RAY_SESSION"


@pytest.fixture(scope="session")
def v2v4real() -> Path:
    """Root of the V2V4Real files; tests that need them skip on a machine without them."""
    if not (V2V4REAL / "labels" / "test" / "seqmap.txt").is_file():
        pytest.skip(f"V2V4Real data not found at {V2V4REAL}")
    return V2V4REAL


# the V2V4Real reference runs cross-checked against py-motmetrics and TrackEval (run, IoU gate)
CROSSCHECK_RUNS = (("cobevt_ab3dmot", 0.25), ("multisensor_constant_cov", 0.25),
                   ("late_fusion_ab3dmot", 0.5))


@pytest.fixture(scope="session", params=CROSSCHECK_RUNS,
                ids=[f"{n}-{t}" for n, t in CROSSCHECK_RUNS])
def reference_crosscheck(request, v2v4real):
    """``(ours, motmetrics, TrackEval)`` of a reference run under ``strict`` (``libcheck``)."""
    from libcheck import crosscheck

    from trackenv.data.v2v4real import load_label_folder, read_seqmap
    from trackenv.metrics import load_track_folder

    name, iou_threshold = request.param
    seqmap = read_seqmap(v2v4real / "labels" / "test" / "seqmap.txt")
    labels = load_label_folder(v2v4real / "labels" / "test", seqmap)
    tracks = load_track_folder(v2v4real / "reference" / "tracks" / name, seqmap)
    return crosscheck(tracks, labels, seqmap, iou_threshold=iou_threshold)


@pytest.fixture(scope="session")
def ray_local():
    """A local Ray instance (2 CPUs) for the whole session, its workers importing this checkout
    and marked with ``RAY_SESSION_VAR`` = this process's id (so a test can tell them from other
    Ray instances' workers on the machine); shut down at the end."""
    import os

    ray = pytest.importorskip("ray")
    path = os.pathsep.join(p for p in (str(REPO), os.environ.get("PYTHONPATH", "")) if p)
    env = {"PYTHONPATH": path, "OMP_NUM_THREADS": "1", RAY_SESSION_VAR: str(os.getpid())}
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, logging_level="warning",
             runtime_env={"env_vars": env})
    yield ray
    ray.shutdown()
