"""Environment shells of :mod:`trackenv.envs.functional`: gymnasium (:mod:`.gym_env`) and TorchRL
(:mod:`.torchrl_env`).

Importing this package registers the gymnasium ids below (entry points as strings: nothing but
gymnasium's registry is imported here; torch loads when an env is made):

| id | entry point | vector entry point |
|---|---|---|
| ``trackenv/CoopTrack-v0`` | ``CoopTrackEnv`` | ``CoopTrackVectorEnv`` |
| ``trackenv/V2V4Real-v0`` | ``V2V4RealEnv`` (``data_root=``) | ``V2V4RealVectorEnv`` |

(classes of ``trackenv.envs.gym_env``).
"""

from __future__ import annotations

from gymnasium.envs.registration import register, registry

__all__ = ["ENV_IDS", "register_envs"]

_MODULE, _VECTOR_MODULE = "trackenv.envs.gym_env", "trackenv.envs.vector_env"
_ENTRY_POINTS = {
    "trackenv/CoopTrack-v0": ("CoopTrackEnv", "CoopTrackVectorEnv"),
    "trackenv/V2V4Real-v0": ("V2V4RealEnv", "V2V4RealVectorEnv"),
}
ENV_IDS = tuple(_ENTRY_POINTS)


def register_envs() -> None:
    """Register the trackenv ids with gymnasium (once; later calls do nothing)."""
    for env_id, (single, vector) in _ENTRY_POINTS.items():
        if env_id not in registry:
            register(id=env_id, entry_point=f"{_MODULE}:{single}",
                     vector_entry_point=f"{_VECTOR_MODULE}:{vector}")


register_envs()
