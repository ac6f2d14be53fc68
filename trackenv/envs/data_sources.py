"""The envs' and learners' data loaders: V2V4Real files or a synthetic scenario as a
:class:`trackenv.envs.track_data.TrackData` (the one padded container, re-exported here), labels and
poses included. :meth:`TrackData.padded` fixes ``D`` and :meth:`TrackData.with_features`
precomputes the positional features, so that an env step only indexes them.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from trackenv.data import synthetic
from trackenv.data.v2v4real import (
    load_detection_folders,
    load_label_folder,
    read_seqmap,
)
from trackenv.envs.track_data import TrackData, pad_detections
from trackenv.geometry.ego_motion import relative_motion

__all__ = ["TrackData", "load_v2v4real", "from_scenario", "default_data", "load_data"]

_POSE_DIM = 4


def load_v2v4real(data_root, *, split: str = "test", cavs: Sequence[str] = ("ego", "1"),
                  detector: str = "pointpillars") -> TrackData:
    """The V2V4Real files: ``data_root/detections/<detector>/<split>/<cav>/NNNN.txt`` per CAV
    (receiver first) and ``data_root/labels/<split>/``. No CAV poses and no BEV maps: only the
    receiver's pose (the identity) is known."""
    root = Path(data_root)
    if not cavs:
        raise ValueError("cavs must name at least one CAV folder")
    seqmap = read_seqmap(root / "labels" / split / "seqmap.txt")
    folders = [root / "detections" / detector / split / c for c in cavs]
    dets = load_detection_folders(folders, seqmap)
    labels = load_label_folder(root / "labels" / split, seqmap)
    return pad_detections([(e, dets[e.name]) for e in seqmap],
                          labels=[labels[e.name] for e in seqmap], cav_names=cavs)


def from_scenario(scenario) -> TrackData:
    """A synthetic :class:`trackenv.data.synthetic.Scenario`: detections, labels, the poses as
    the receiver estimates them (all known) and one BEV map per detection."""
    seqs = scenario.sequences
    entries = scenario.seqmap
    n, t_max, c = len(seqs), max(s.num_frames for s in seqs), seqs[0].num_cavs
    pose = torch.zeros(n, t_max, c, _POSE_DIM, dtype=torch.float64)
    pose_valid = torch.zeros(n, t_max, c, dtype=torch.bool)
    for i, s in enumerate(seqs):
        cav_pose = torch.from_numpy(np.asarray(s.cav_pose, dtype=np.float64))  # (C, T, 4)
        pose[i, :s.num_frames] = cav_pose.transpose(0, 1)
        pose_valid[i, :s.num_frames] = True
    maps = [np.concatenate([d.bev for d in s.cav]) for s in seqs]

    def bev(row: torch.Tensor) -> torch.Tensor:
        shape = maps[0].shape[1:]
        out = torch.zeros(row.shape + shape, dtype=torch.float64)
        for i, m in enumerate(maps):
            r = row[i]
            valid = r >= 0
            out[i][valid] = torch.from_numpy(m.astype(np.float64))[r[valid]]
        return out

    data = pad_detections(list(zip(entries, [list(s.detections) for s in seqs], strict=True)),
                          labels=[s.labels for s in seqs], cav_names=scenario.cav_names,
                          pose=pose, pose_valid=pose_valid)
    receiver = None
    if all(s.receiver_pose is not None for s in seqs):  # (N, T, 4), the last pose after the end
        receiver = torch.stack([torch.from_numpy(np.asarray(s.receiver_pose, np.float64))[
            torch.arange(t_max).clamp_max(s.num_frames - 1)] for s in seqs])
    motion = None if receiver is None else torch.from_numpy(  # 0 at frame 0, after the end
        np.stack([relative_motion(p.numpy(), "v2v4real") for p in receiver]))
    return dataclasses.replace(data, bev=bev(data.row), receiver_pose=receiver,
                               receiver_motion=motion)


@functools.lru_cache(maxsize=4)
def default_data(*, seed: int = 0, split: str = "train") -> TrackData:
    """The embedded synthetic scenario (:func:`trackenv.data.synthetic.generate`, defaults);
    cached (the data is never modified)."""
    return from_scenario(synthetic.generate(synthetic.SynthConfig(), seed=seed, split=split))


def load_data(*, data_root=None, split: str | None = None, cavs: Sequence[str] = ("ego", "1"),
              detector: str = "pointpillars", data_seed: int = 0) -> TrackData:
    """The envs' data: the V2V4Real files under ``data_root``, else the embedded synthetic
    scenario drawn with ``data_seed``; split ``train`` by default."""
    if data_root is not None:
        return load_v2v4real(data_root, split=split or "train", cavs=tuple(cavs),
                             detector=detector)
    return default_data(seed=data_seed, split=split or "train")

