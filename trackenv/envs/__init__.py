"""Environment shells of :mod:`trackenv.envs.functional`: gymnasium (:mod:`.gym_env`) and TorchRL
(:mod:`.torchrl_env`).

Importing this package registers the gymnasium ids below (entry points as strings: nothing but
gymnasium's registry is imported here; torch loads when an env is made):

| id | entry point | vector entry point | ``D`` (``max_detections``) |
|---|---|---|---|
| ``trackenv/CoopTrack-v0`` | ``CoopTrackEnv`` | ``CoopTrackVectorEnv`` | 96 |
| ``trackenv/V2V4Real-v0`` | ``V2V4RealEnv`` (``data_root=``) | ``V2V4RealVectorEnv`` | 64 |

(classes of ``trackenv.envs.gym_env``). Each id fixes its spaces (:data:`SPACE_DEFAULTS`, the
default ``space_defaults`` keyword of its classes, applied where the config leaves
``max_detections`` None and the env loads the id's own data): the same on every split (and data
seed), so a policy trained on ``split="train"`` runs unchanged on ``split="test"``;
``space_defaults=None``, or a ``data=`` of the user's, sizes ``D`` by the data instead.

``D`` holds every frame measured: V2V4Real (PointPillars, ego + CAV 1) has at most 42 detections
per CAV and frame on train, 44 on test; the synthetic generator (default ``SynthConfig``) at most
72 over data seeds 0..39, train and test (61 on seed 0's train split, 60 on its test split).
``M`` (``max_tracks``) stays ``max_age * C * D`` (256 / 384 with the ``dmstrack`` preset), a bound
no frame can exceed. A frame with more than ``D`` detections (another detector, ``SynthConfig``
or seed) is a ``ValueError`` at ``gym.make`` naming the sequence, frame, CAV and count: pass a
larger ``max_detections``. Detections are never dropped (the env tracks what the files hold, as
the published pipelines do).
"""

from __future__ import annotations

from gymnasium.envs.registration import register, registry

__all__ = ["ENV_IDS", "SPACE_DEFAULTS", "register_envs"]

_MODULE, _VECTOR_MODULE = "trackenv.envs.gym_env", "trackenv.envs.vector_env"
_ENTRY_POINTS = {
    "trackenv/CoopTrack-v0": ("CoopTrackEnv", "CoopTrackVectorEnv"),
    "trackenv/V2V4Real-v0": ("V2V4RealEnv", "V2V4RealVectorEnv"),
}
ENV_IDS = tuple(_ENTRY_POINTS)
# the EnvConfig fields each id fixes where the config leaves them None (module docstring)
SPACE_DEFAULTS = {"trackenv/CoopTrack-v0": {"max_detections": 96},
                  "trackenv/V2V4Real-v0": {"max_detections": 64}}


def register_envs() -> None:
    """Register the trackenv ids with gymnasium (once; later calls do nothing)."""
    for env_id, (single, vector) in _ENTRY_POINTS.items():
        if env_id not in registry:
            register(id=env_id, entry_point=f"{_MODULE}:{single}",
                     vector_entry_point=f"{_VECTOR_MODULE}:{vector}")


register_envs()
