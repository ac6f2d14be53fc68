"""Reading a policy file safely: ``torch.load(weights_only=True)`` and every check before a
network is built (:func:`load_payload`: format, a ``config`` mapping, a ``state_dict`` of
tensors; :func:`build_network`: the declared shapes compared on the ``meta`` device with the
weights and :data:`MAX_PARAMETERS`; :func:`check_scale`: a stored scale bounded); a broken,
pickled, foreign or oversized file is a one-line ``ValueError`` naming it."""

from __future__ import annotations

import math
from pathlib import Path

import torch
from torch import nn

__all__ = ["MAX_PARAMETERS", "load_payload", "build_network", "load_weights", "check_scale",
           "describe_load_error"]

MAX_PARAMETERS = 50_000_000  # a policy file's network (200 MB float32; the shipped: < 1e6)


def load_payload(path, fmt: str, what: str, *, map_location="cpu") -> dict:
    """The dict of a trackenv network file of format ``fmt`` (``torch.load(weights_only=True)``)
    with a ``config`` mapping and a ``state_dict`` of tensors; a broken, pickled or foreign file
    is the one-line ``ValueError`` ``what (why)``."""
    try:
        payload = torch.load(Path(path), map_location=map_location, weights_only=True)
    except (FileNotFoundError, IsADirectoryError, PermissionError):
        raise
    except Exception as exc:  # torch.load raises many kinds on a broken file
        raise ValueError(f"{what} ({describe_load_error(exc)})") from None
    if not isinstance(payload, dict) or payload.get("format") != fmt:
        found = payload.get("format") if isinstance(payload, dict) else type(payload).__name__
        raise ValueError(f"{what} (format {found!r}, expected {fmt!r})")
    for key, kind in (("config", "a mapping of the network's fields"),
                      ("state_dict", "a mapping of tensors")):
        value = payload.get(key)
        if not isinstance(value, dict) or (key == "state_dict" and not all(
                isinstance(k, str) and isinstance(v, torch.Tensor) for k, v in value.items())):
            shown = "missing" if key not in payload else f"{type(value).__name__} {value!r}"
            raise ValueError(f"{what} ({key}: expected {kind}, got {shown[:80]})")
    return payload


def build_network(make, config, payload: dict, what: str) -> nn.Module:
    """``make(config)`` with the payload's ``state_dict``, the shapes its config declares
    checked first on the ``meta`` device (nothing allocated): against
    :data:`MAX_PARAMETERS` and against the weights' shapes (a config declaring
    ``hidden: [50000, 50000]`` beside small weights is refused before 10 GB are allocated)."""
    with torch.device("meta"):
        declared = {k: tuple(v.shape) for k, v in make(config).state_dict().items()}
    count = sum(math.prod(shape) for shape in declared.values())
    if count > MAX_PARAMETERS:
        raise ValueError(f"{what} (its config declares {count} parameters, above the bound"
                         f" {MAX_PARAMETERS})")
    weights = {k: tuple(v.shape) for k, v in payload["state_dict"].items()}
    if weights != declared:
        missing, extra = sorted(set(declared) - set(weights)), sorted(set(weights) - set(declared))
        wrong = [k for k in declared if k in weights and weights[k] != declared[k]]
        why = (f"missing {missing[0]!r}" if missing else f"unexpected {extra[0]!r}" if extra
               else f"{wrong[0]!r} of shape {list(weights[wrong[0]])}, the config declares"
                    f" {list(declared[wrong[0]])}")
        raise ValueError(f"{what} of this architecture (state_dict: {why})")
    return load_weights(make(config), payload, what)


def load_weights(net: nn.Module, payload: dict, what: str) -> nn.Module:
    """``net`` with the payload's ``state_dict``; other weights: ``what of this architecture``."""
    try:
        net.load_state_dict(payload["state_dict"])
    except (RuntimeError, KeyError, TypeError) as exc:
        raise ValueError(f"{what} of this architecture ({describe_load_error(exc)})") from None
    return net


def describe_load_error(exc: BaseException) -> str:
    """One line for a ``torch.load`` failure: the unpickler's own reason where
    ``weights_only`` refused an object (``... unsupported GLOBAL posix.system ...``), else the
    first line of the message (or the exception's name)."""
    lines = [line.strip() for line in str(exc).strip().splitlines() if line.strip()]
    if lines and lines[0].startswith("Weights only load failed"):
        reasons = [line for line in lines[1:]
                   if not line.startswith(("Please file", "Check the documentation"))]
        return "refused by weights_only loading" + (f": {reasons[0]}" if reasons else "")
    return lines[0] if lines else type(exc).__name__


def check_scale(path, key: str, value, high: float) -> float:
    """A policy file's scale ``value`` of ``key`` (``action_scale``, ``track_score_scale``): a
    number in ``(0, high]``, else a one-line ``ValueError`` naming the file, key and value."""
    if (isinstance(value, bool) or not isinstance(value, int | float)
            or not (math.isfinite(value) and 0 < value <= high)):
        raise ValueError(f"{path}: {key} must be a number in (0, {high:g}] ({value!r})")
    return float(value)
