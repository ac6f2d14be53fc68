"""The run configuration of ``trackenv track --config FILE`` (:class:`TrackRunConfig`): the
preset and its overrides, the policy, the existence checkpoint, the V2V link and the per-class
overrides, read with errors that name the file and the key (:func:`load_run_config`)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from trackenv.config_io import load_config
from trackenv.data.v2v_link import LinkConfig, links_from_config
from trackenv.tracker import TrackerConfig
from trackenv.tracker.existence_model import load_existence

__all__ = ["PRESETS", "TrackRunConfig", "load_run_config"]

PRESETS = ("ab3dmot", "dmstrack")


@dataclass(frozen=True)
class TrackRunConfig:
    """A ``--config`` YAML file: tracker ``preset``, ``overrides`` of its
    :class:`~trackenv.tracker.TrackerConfig` fields, optional ``policy`` checkpoint path (with
    ``trust_code: true``, the opt-in of ``--trust-code``, also a TorchScript archive) and
    optional ``existence`` checkpoint path (a learned existence score,
    :mod:`trackenv.tracker.existence_model`; relative paths are relative to the working directory)
    and the V2V ``link`` (:class:`~trackenv.data.v2v_link.LinkConfig` fields: one mapping for every
    CAV after the receiver, or a list of one mapping per CAV). ``classes``: per-class overrides
    under ``--category`` (``{car: {motion_model: ctra}, ...}``), applied on top of the class's
    AB3DMOT settings."""

    preset: str = "dmstrack"
    overrides: dict[str, Any] = field(default_factory=dict)
    policy: str | None = None
    trust_code: bool = False
    existence: str | None = None
    link: dict[str, Any] | list[dict[str, Any]] | None = None
    classes: dict[str, dict[str, Any]] = field(default_factory=dict)

    def __post_init__(self):
        if self.preset not in PRESETS:
            raise ValueError(f"preset must be one of {PRESETS} ({self.preset!r})")
        if not isinstance(self.overrides, dict):
            raise ValueError(f"overrides must be a mapping ({self.overrides!r})")
        if not isinstance(self.classes, dict) or not all(
                isinstance(v, dict) for v in self.classes.values()):
            raise ValueError(f"classes must map class names to overrides ({self.classes!r})")
        links_from_config(self.link)

    def links(self, num_cavs: int) -> tuple[LinkConfig, ...] | None:
        """One link per CAV after the receiver (None: perfect links)."""
        return links_from_config(self.link, num_cavs)

    def tracker_config(self) -> TrackerConfig:
        fields = {**TrackerConfig.preset(self.preset).to_dict(), **self.overrides}
        if self.existence is not None:
            fields["existence"], fields["existence_hidden"] = load_existence(self.existence)
        return TrackerConfig.from_dict(fields)


def load_run_config(path) -> TrackRunConfig:
    """Read a ``--config`` file; errors name the file and the key."""
    run_config = load_config(path, TrackRunConfig)
    try:
        config = run_config.tracker_config()
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{path}: overrides: {exc}") from None
    for name, values in run_config.classes.items():
        try:
            TrackerConfig.from_dict({**config.to_dict(), **values})
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{path}: classes: {name}: {exc}") from None
    return run_config
