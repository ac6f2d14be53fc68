"""Outside policies for ``trackenv track``: an actor loaded from a file or a Python factory.

An actor maps the env's observation (a TensorDict of batch ``[B]``, the keys of
:func:`trackenv.envs.observation.observe`: ``boxes (B, C, D, 7)``, ``score``, ``det_mask``, ``cav``,
``pos (B, C, D, 18)``, ``pos_valid``, ``t``, and ``age`` over a V2V link) to one holding
``"action" (B, C, D, 10)`` in ``[-1, 1]``, as :func:`trackenv.envs.rollout.rollout_tracks` and
:func:`trackenv.envs.torchrl_env.evaluate_policy` call it. :func:`load_actor` reads:

- a **trackenv checkpoint** (``torch.load(weights_only=True)``): its ``format`` field picks
  the loader (:data:`CHECKPOINT_LOADERS`; the covariance network of
  :mod:`trackenv.policy.covariance_network`);
- a **TorchScript archive** (``torch.jit.save``), only with ``trust_code=True`` (the CLI's
  ``--trust-code``): it is code, not data: ``torch.jit.load`` runs the archive's TorchScript
  (a scripted ``__setstate__`` runs while it loads and can read and write files, e.g. through
  ``torch.from_file(path, shared=True)``). Without the opt-in it is recognised by its zip entries
  (:func:`is_torchscript`, nothing in it read or run) and refused in one line. Its ``forward``
  takes the observation as ``obs: Dict[str, Tensor]`` or observation keys by name
  (``forward(self, score: Tensor, det_mask: Tensor)``), and returns the action ``Tensor`` or a
  ``Dict[str, Tensor]`` holding ``"action"``;
- ``pkg.module:factory`` (code as well, named by the caller: ``--policy-module``):
  ``factory()`` (imported) returns a TensorDict -> TensorDict actor (``TensorDictModule``,
  ``ProbabilisticActor``, ...), with optional ``weights``: a ``state_dict`` file
  (``torch.load(weights_only=True)``).

Every actor runs under ``InteractionType.DETERMINISTIC`` (a ``ProbabilisticActor`` gives its
distribution's mode) without gradients. :func:`actor_config` is the env configuration an actor
runs behind (its stored action scale; a life-cycle actor's track actions and score scale):
``trackenv track --policy`` and its Ray workers pass the actor and that configuration to
:func:`trackenv.envs.tracking_runs.track_sequences` / :func:`trackenv.envs.rollout.run_batch`,
whose frame loop gives it the env's observation of each frame (the one path of
``rollout_tracks``). Anything else (a pickled object, a foreign file, a bad spec) is a
one-line ``ValueError`` naming it.
"""

from __future__ import annotations

import atexit
import dataclasses
import importlib
import os
import re
import sys
import threading
import warnings
import zipfile
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path

import torch
from tensordict import TensorDictBase
from tensordict.nn import InteractionType, set_interaction_type

from trackenv.envs.env_config import ACTION_DIM, EnvConfig
from trackenv.policy.covariance_network import CHECKPOINT_FORMAT as COVARIANCE_FORMAT
from trackenv.policy.covariance_network import checkpoint_actions, covariance_module, load_policy
from trackenv.policy.lifecycle_network import CHECKPOINT_FORMAT as LIFECYCLE_FORMAT
from trackenv.policy.lifecycle_network import MAX_TRACK_SCORE_SCALE, load_lifecycle_policy
from trackenv.policy.policy_files import check_scale, describe_load_error
from trackenv.tracker import TrackerConfig

__all__ = ["Actor", "CHECKPOINT_LOADERS", "load_actor", "is_torchscript", "actor_config"]

_FACTORY = re.compile(r"^[A-Za-z_][\w.]*:[A-Za-z_][\w.]*$")
_WAIT_SLICE_S = 0.05  # how often a thread waiting for a policy call looks for Ctrl-C
_INTERRUPTED_STATUS = 130  # 128 + SIGINT


@dataclass(frozen=True)
class Actor:
    """A loaded outside policy."""

    policy: Callable[[TensorDictBase], TensorDictBase]
    """observation TensorDict ``[B]`` -> the same with ``"action" (B, C, D, 10)``"""
    source: str
    """the file or ``module:factory`` it came from (named in errors)"""
    action_scale: float | None = None
    """``s = action_scale * action`` stored with the policy (None: the env's default)"""
    action_map: str | None = None
    """the action map it acts through (``EnvConfig.action_map``; a trackenv checkpoint's
    recorded one, DMSTrack's where it records none; None: the env's, for code policies)"""
    track_score_scale: float | None = None
    """None: a covariance actor (``"action" (B, C, D, 10)``); else a life-cycle actor
    (``("action", "residuals")``, ``("action", "track")``; ``EnvConfig.track_actions``) and the
    score scale it was trained with"""
    any_width: bool = False
    """whether it acts on each detection and track on its own, whatever the padding (trackenv's
    checkpoints): the sequence runner then shows it each frame at that frame's own width
    (:func:`trackenv.envs.rollout.run_batch`)"""
    frame_action: Callable | None = None
    """one frame's action from its numpy observation, without a TensorDict (trackenv's
    life-cycle checkpoints, which run deterministically:
    :meth:`~trackenv.policy.lifecycle_network.LifecycleActor.deterministic_action`); the
    sequence runner calls it instead of ``policy`` (None: ``policy``)"""
    planned_actions: Callable | None = None
    """``(data, sequences, widths) ->`` the actions of every frame at once (``.frame(t)``, ``(B,
    C, widths[t], 10)``), for an actor whose action at a detection depends on that detection's
    observation only (trackenv's covariance checkpoints:
    :func:`trackenv.policy.frame_batches.covariance_actions`): the sequence runner computes them
    before its frame loop (None: ``policy``, frame by frame)"""

    def __call__(self, obs: TensorDictBase) -> TensorDictBase:
        seen = _observed(obs)
        with torch.no_grad(), set_interaction_type(InteractionType.DETERMINISTIC):
            try:
                out = self.policy(obs)
            except ValueError as exc:
                if str(exc).startswith(f"{self.source}: "):  # already names the actor
                    raise
                raise ValueError(f"{self.source}: the actor raised {_first_line(exc)}") from None
            except Exception as exc:  # noqa: BLE001 - the actor is outside code (MemoryError too)
                raise ValueError(f"{self.source}: the actor raised {_first_line(exc)}") from None
        changed = [k for k, (t, version) in seen.items() if _changed(obs, out, k, t, version)]
        if changed:
            raise ValueError(f"{self.source}: the actor changed the observation's {changed[0]!r}"
                             " (an actor adds its action; the observation is the env's)")
        key = "action" if self.track_score_scale is None else ("action", "residuals")
        action = out.get(key, None) if isinstance(out, TensorDictBase) else None
        if not isinstance(action, torch.Tensor):
            raise ValueError(f"{self.source}: the actor wrote no {key!r} (got"
                             f" {type(out).__name__})")
        expected = tuple(obs["det_mask"].shape) + (ACTION_DIM,)
        if tuple(action.shape) != expected:
            raise ValueError(f"{self.source}: action of shape {tuple(action.shape)}, expected"
                             f" (B, C, D, {ACTION_DIM}) = {expected}")
        if not torch.isfinite(action).all():
            raise ValueError(f"{self.source}: the actor's action is not finite"
                             f" ({action[~torch.isfinite(action)][0].item()})")
        return out


def _first_line(exc: BaseException) -> str:
    """``Type: first line of the message`` of an exception an actor raised."""
    lines = [line.strip() for line in str(exc).splitlines() if line.strip()]
    return type(exc).__name__ + (f": {lines[0]}" if lines else "")


def _observed(obs: TensorDictBase) -> dict:
    """``{key: (tensor, version)}`` of the observation's entries before the actor runs."""
    return {k: (t, t._version) for k, t in obs.items(include_nested=True, leaves_only=True)}


def _changed(obs: TensorDictBase, out, key, tensor: torch.Tensor, version: int) -> bool:
    """Whether the actor replaced (in ``obs`` or its output) or wrote into the entry ``key``."""
    outs = [obs] + ([out] if isinstance(out, TensorDictBase) and out is not obs else [])
    return tensor._version != version or any(o.get(key, tensor) is not tensor for o in outs)


def _covariance_actor(path: Path, payload: dict) -> Actor:
    """A covariance network (:func:`trackenv.policy.covariance_network.save_policy`): ``action =
    tanh(net(obs))``."""
    net = load_policy(path).eval()
    if net.config.use_bev:
        raise ValueError(f"{path}: the network needs BEV maps, which detection files do not have")
    actions = checkpoint_actions(payload, str(path))  # the scale checked (check_scale)
    module = covariance_module(net)
    return Actor(module, str(path), actions.get("action_scale"), actions["action_map"],
                 any_width=True, planned_actions=module.planned_actions)


def _lifecycle_actor(path: Path, payload: dict) -> Actor:
    """A life-cycle policy (:func:`trackenv.policy.lifecycle_network.save_lifecycle_policy`)."""
    scale = check_scale(path, "track_score_scale",
                        payload.get("track_score_scale", EnvConfig().track_score_scale),
                        MAX_TRACK_SCORE_SCALE)
    actor = load_lifecycle_policy(path)
    return Actor(actor, str(path), track_score_scale=scale, any_width=True,
                 frame_action=actor.deterministic_action)


# checkpoint ``format`` -> loader(path, payload); other trackenv policy formats register here
CHECKPOINT_LOADERS: dict[str, Callable[[Path, dict], Actor]] = {
    COVARIANCE_FORMAT: _covariance_actor,
    LIFECYCLE_FORMAT: _lifecycle_actor,
}


def is_torchscript(path) -> bool:
    """Whether ``path`` is a TorchScript archive, from its zip entry names alone (nothing
    unpickled or run): a ``code/`` folder or a ``constants.pkl`` (``torch.save``'s zip has
    neither; ``torch.load`` hands an archive with ``constants.pkl`` to ``torch.jit.load``, or
    refuses it under ``weights_only=True``)."""
    try:
        with zipfile.ZipFile(path) as archive:
            names = archive.namelist()
    except (zipfile.BadZipFile, OSError, ValueError, EOFError):
        return False
    return any("/code/" in n or n.startswith("code/") or n.endswith("constants.pkl")
               for n in names)


class _ScriptActor:
    """A TorchScript module called on the observation (module docstring's convention)."""

    def __init__(self, module: torch.jit.ScriptModule, path: Path):
        args = module.forward.schema.arguments[1:]  # after self
        self.module, self.path = module, path
        self.by_dict = len(args) == 1 and str(args[0].type) == "Dict[str, Tensor]"
        self.names = [a.name for a in args if not a.has_default_value()]

    def __call__(self, obs: TensorDictBase) -> TensorDictBase:
        if self.by_dict:
            inputs = ({k: obs[k] for k in obs.keys()},)
        else:
            missing = [n for n in self.names if n not in obs.keys()]
            if missing:
                raise ValueError(f"{self.path}: forward takes {missing[0]!r}, not an observation"
                                 f" key ({', '.join(sorted(obs.keys()))})")
            inputs = tuple(obs[n] for n in self.names)
        out = interruptible(self.module, *inputs)
        obs = obs.clone(False)
        if isinstance(out, torch.Tensor):
            expected = tuple(obs["det_mask"].shape) + (ACTION_DIM,)
            if tuple(out.shape) != expected:
                raise ValueError(f"{self.path}: action of shape {tuple(out.shape)}, expected"
                                 f" (B, C, D, {ACTION_DIM}) = {expected}")
            obs["action"] = out
        elif isinstance(out, dict):
            obs.update(out)
        else:
            raise ValueError(f"{self.path}: forward returned {type(out).__name__}, not a Tensor"
                             " or Dict[str, Tensor]")
        return obs


def interruptible(fn, *args):
    """``fn(*args)`` (without gradients) in a daemon thread that this one waits for.

    A TorchScript ``forward`` runs in torch's C++ interpreter (the GIL released) and does not
    return to Python until it ends, and Python runs its Ctrl-C handler (``KeyboardInterrupt``)
    only between bytecodes of the main thread: a looping scripted policy called directly ignored
    Ctrl-C. Here the main thread waits in short slices, so the ``KeyboardInterrupt`` is raised
    at once and the command cleans up; a thread still running then is left to the process,
    which ends with ``os._exit(130)`` after the cleanup (letting the C++ runtime tear down under
    a running interpreter aborts instead)."""
    result: dict = {}
    done = threading.Event()  # not Thread.join: an interrupted join marks the thread stopped

    def target():
        try:
            with torch.no_grad():
                result["out"] = fn(*args)
        except BaseException as exc:  # noqa: BLE001 - re-raised in the waiting thread
            result["exc"] = exc
        finally:
            done.set()

    try:
        threading.Thread(target=target, name="trackenv-policy", daemon=True).start()
        while not done.wait(_WAIT_SLICE_S):
            pass
    except BaseException:
        if not done.is_set():
            atexit.register(_exit_now, _INTERRUPTED_STATUS)
        raise
    if "exc" in result:
        raise result["exc"]
    return result["out"]


def _exit_now(status: int) -> None:
    """End the process at once (a policy thread is still running: module docstring)."""
    for stream in (sys.stdout, sys.stderr):
        stream.flush()
    os._exit(status)


def _script_actor(path: Path) -> Actor:
    with warnings.catch_warnings():  # torch 2.13 deprecates TorchScript; it still loads
        warnings.simplefilter("ignore", DeprecationWarning)
        try:
            module = torch.jit.load(str(path), map_location="cpu")
        except Exception as exc:  # noqa: BLE001 - a broken archive raises many kinds
            raise ValueError(f"{path}: not a loadable TorchScript archive"
                             f" ({describe_load_error(exc)})") from None
    return Actor(_ScriptActor(module.eval(), path), str(path))


def _file_actor(path: Path, trust_code: bool) -> Actor:
    if not path.is_file():
        raise ValueError(f"{path}: no such policy file")
    if is_torchscript(path):
        if not trust_code:
            raise ValueError(f"{path} is a TorchScript archive, which runs code when loaded"
                             " (it can read and write files); pass --trust-code if you trust"
                             " it, or export a trackenv checkpoint")
        return _script_actor(path)
    what = f"{path}: not a trackenv policy checkpoint or TorchScript archive"
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - torch.load raises many kinds on a foreign file
        raise ValueError(f"{what} ({describe_load_error(exc)})") from None
    fmt = payload.get("format") if isinstance(payload, dict) else None
    if fmt not in CHECKPOINT_LOADERS:
        found = f"format {fmt!r}" if isinstance(payload, dict) else type(payload).__name__
        raise ValueError(f"{what} ({found}; known formats: {', '.join(CHECKPOINT_LOADERS)})")
    return CHECKPOINT_LOADERS[fmt](path, payload)


def _state_dict(weights: Path) -> Mapping:
    """A ``state_dict`` file (or a mapping holding one under ``"state_dict"``)."""
    if is_torchscript(weights):
        raise ValueError(f"{weights}: a TorchScript archive, not a state dict (torch.save of"
                         " actor.state_dict())")
    try:
        payload = torch.load(weights, map_location="cpu", weights_only=True)
    except (FileNotFoundError, IsADirectoryError):
        raise ValueError(f"{weights}: no such weights file") from None
    except Exception as exc:  # noqa: BLE001
        raise ValueError(f"{weights}: not a state dict ({describe_load_error(exc)})") from None
    if isinstance(payload, Mapping) and isinstance(payload.get("state_dict"), Mapping):
        payload = payload["state_dict"]
    if not isinstance(payload, Mapping):
        raise ValueError(f"{weights}: not a state dict ({type(payload).__name__})")
    return payload


def _factory_actor(spec: str, weights: Path | None) -> Actor:
    if not _FACTORY.match(spec):
        raise ValueError(f"{spec}: expected pkg.module:factory")
    module_name, attr = spec.split(":")
    try:
        obj = importlib.import_module(module_name)
    except ImportError as exc:
        raise ValueError(f"{spec}: cannot import {module_name} ({exc})") from None
    for part in attr.split("."):
        if not hasattr(obj, part):
            raise ValueError(f"{spec}: {module_name} has no {attr!r}")
        obj = getattr(obj, part)
    try:
        actor = obj()
    except Exception as exc:  # noqa: BLE001 - the factory is outside code
        raise ValueError(f"{spec}: the factory raised {type(exc).__name__}: {exc}") from None
    if not callable(actor):
        raise ValueError(f"{spec}: the factory returned {type(actor).__name__}, not a callable")
    if weights is not None:
        if not isinstance(actor, torch.nn.Module):
            raise ValueError(f"{spec}: weights need an nn.Module, got {type(actor).__name__}")
        try:
            actor.load_state_dict(_state_dict(weights))
        except (RuntimeError, KeyError, TypeError) as exc:
            raise ValueError(f"{weights}: does not fit {spec}"
                             f" ({describe_load_error(exc)})") from None
    if isinstance(actor, torch.nn.Module):
        actor.eval()
    return Actor(actor, spec)


def load_actor(spec, weights=None, *, factory: bool | None = None,
               trust_code: bool = False) -> Actor:
    """The actor of ``spec``: a policy file (trackenv checkpoint; a TorchScript archive only with
    ``trust_code``, refused before anything in it runs otherwise) or ``pkg.module:factory`` with
    optional ``weights`` (a ``state_dict`` file; only with a factory). ``factory``: whether
    ``spec`` is a factory (None: a ``pkg.module:factory`` that is not a file is one). One-line
    ``ValueError`` naming the file or spec on bad input."""
    text = str(spec)
    if factory is None:
        factory = bool(_FACTORY.match(text)) and not Path(text).exists()
    if factory:
        return _factory_actor(text, None if weights is None else Path(weights))
    if weights is not None:
        raise ValueError(f"{weights}: weights go with a pkg.module:factory, not a file ({text})")
    return _file_actor(Path(text), trust_code)


def actor_config(actor: Actor, config: TrackerConfig | EnvConfig) -> EnvConfig:
    """The env configuration ``actor`` runs behind: ``config`` (a tracker configuration is
    ``EnvConfig(tracker=config)``) with the actor's stored ``action_scale`` and ``action_map``;
    for a life-cycle actor also ``track_actions`` with its ``track_score_scale``, over whole
    sequences."""
    env = config if isinstance(config, EnvConfig) else EnvConfig(tracker=config)
    if actor.action_scale is not None:
        env = dataclasses.replace(env, action_scale=actor.action_scale)
    if actor.action_map is not None:
        env = dataclasses.replace(env, action_map=actor.action_map)
    if actor.track_score_scale is not None:
        env = dataclasses.replace(env, window=None, track_actions=True,
                                  track_score_scale=actor.track_score_scale)
    return env
