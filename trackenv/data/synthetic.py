"""Seeded synthetic cooperative-driving scenarios: trackenv's embedded default data.

A fresh machine has no V2V4Real files, so trackenv brings its own: scenes at 10 Hz on straight
roads, curves and signalled intersections (:mod:`trackenv.data.synthetic_world`; the
``manoeuvres`` scenario adds traffic that slows for bends and turns and brakes hard,
:data:`SCENARIOS`), two or more
CAVs among the traffic, and per CAV a LiDAR-like detector with range limit, occlusion, misses,
false positives, yaw flips, range / occlusion / viewing-angle dependent box noise, localisation
error, scores correlated with box quality and a small BEV map per detection
(:mod:`trackenv.data.synthetic_sensor`). Everything is a pure function of ``(config, seed,
split)``; the same inputs give the same bytes.

Conventions are those of the V2V4Real files (``docs/tracker-spec.md``, Inputs): CAV 0 is
the receiver (the ego) and every box is in its frame, file ``x`` forward, ``y`` the height of the
box's geometric centre above the ego's LiDAR (up), ``z`` to the left, heading
``(cos ry, sin ry)`` in the ``(x, z)`` plane; the evaluator and tracker read them as KITTI boxes,
exactly as they read the real files. Labels are the vehicles (not the ego) inside
``area`` that at least one CAV sees well enough to annotate (visibility
``>= label_min_visibility`` within ``label_range`` of that CAV); track ids are vehicle indices.

On disk (the V2V4Real layout, so the same readers serve both)::

    DIR/labels/<split>/NNNN.txt, DIR/labels/<split>/seqmap.txt
    DIR/detections/<split>/<cav>/NNNN.txt      cav folders: ego, 1, 2, ...
    DIR/detections/<split>/NNNN.npz            poses, BEV maps, true noise std (see below)
    DIR/detections/<split>/synth.yaml          seed and config that made the split
    DIR/poses/<split>/NNNN.txt, DIR/oxts/<split>/NNNN.txt   the receiver's world pose per frame

``NNNN.npz`` holds ``cav_pose (C, T, 4)`` (the pose ``(tx, ty, tz, yaw)`` of each CAV in the
ego frame as the receiver knows it: with localisation error), ``cav_pose_true (C, T, 4)``, and
for each CAV folder name ``k``, aligned with the rows of its detection file: ``frame_k (N,)``,
``noise_std_k (N, 10)`` (true noise std in the tracker's state order ``x y z ry l w h vx vy
vz``; the velocity entries are the RMS error of a zero initial velocity, ``sqrt(v^2 +
velocity_floor^2)`` with ``v`` the object's ego-frame displacement per frame; false positives
get ``fp_std``), ``bev_k (N, 2, S, S)`` float32, ``target_k (N,)`` (vehicle id, -1 for a false
positive), ``visibility_k (N,)`` and ``box_local_k (N, 7)`` (internal order, sending CAV's
frame). A pose maps a local point ``(x, y, z)`` to ``(c x - s z + tx, y + ty, s x + c z + tz)``
and a local yaw ``a`` to ``a + yaw``.

The receiver's own pose in the world (true, as a vehicle's GPS/IMU would give it), one line per
frame, in two formats (:mod:`trackenv.data.poses`): ``poses/`` plain ``frame x y z yaw`` (world
ground plane ``(x, z)``, ``y`` the LiDAR's height, yaw as the boxes'), ``oxts/`` KITTI oxts;
``trackenv track --poses DIR/poses/<split> --axes v2v4real`` compensates the receiver's motion.

The oracle covariance (:func:`oracle_residuals`): the tracker's learned covariance is
``d = (sqrt(P0_def) + s)^2`` (``P0_def = I`` for ``dmstrack``), so the true std as residual is
``s = sigma_true - sqrt(P0_def)``.
"""

from __future__ import annotations

import dataclasses
import io
import math
import os
import zipfile
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from trackenv.config_io import from_dict, to_dict
from trackenv.data.poses import write_oxts, write_pose_file
from trackenv.data.synthetic_scene import SceneConfig, _check_unit
from trackenv.data.synthetic_sensor import (
    NOISE_DIM,
    CavDetections,
    LocalisationConfig,
    SensorConfig,
    ego_frame_boxes,
    ego_frame_velocity,
    observe,
    relative_poses,
    sensor_origin,
)
from trackenv.data.synthetic_world import simulate_world
from trackenv.data.v2v4real import (
    DataFormatError,
    DetectionTable,
    SeqMapEntry,
    TrackTable,
    load_detection_folders,
    load_label_folder,
    read_seqmap,
    write_detections,
    write_seqmap,
    write_tracking,
)

__all__ = [
    "SynthConfig",
    "SequenceData",
    "Scenario",
    "SPLITS",
    "SCENARIOS",
    "cav_folder_names",
    "generate",
    "generate_sequence",
    "write_scenario",
    "load_scenario",
    "oracle_residuals",
    "oracle_rows",
    "oracle_residual_fn",
    "to_internal",
]

SPLITS = ("train", "test")
SCENARIOS = ("default", "manoeuvres")  # SynthConfig.default(scenario=...)
CAR_TYPE = 2  # AB3DMOT detection type of a car
_FILE_FROM_INTERNAL = [6, 5, 4, 0, 1, 2, 3]  # (x y z ry l w h) -> (h w l x y z ry)
_INTERNAL_FROM_FILE = [3, 4, 5, 6, 2, 1, 0]  # (h w l x y z ry) -> (x y z ry l w h)
_ZIP_TIME = (1980, 1, 1, 0, 0, 0)  # fixed member timestamps: same seed, same bytes
_CONFIG_FILE = "synth.yaml"


@dataclass(frozen=True)
class SynthConfig:
    """Everything that defines a synthetic split besides the seed."""

    sequences: int = 4
    scene: SceneConfig = field(default_factory=SceneConfig)
    sensor: SensorConfig = field(default_factory=SensorConfig)
    localisation: LocalisationConfig = field(default_factory=LocalisationConfig)
    label_min_visibility: float = 0.3
    label_range: float = 70.0  # from the CAV that sees it (m)

    def __post_init__(self):
        if self.sequences < 1:
            raise ValueError(f"sequences must be >= 1, got {self.sequences}")
        _check_unit("label_min_visibility", self.label_min_visibility)
        if not (0 < self.label_range <= self.sensor.range_max):
            raise ValueError(f"label_range must be in (0, sensor.range_max = "
                             f"{self.sensor.range_max}], got {self.label_range}")

    @staticmethod
    def default(*, sequences: int | None = None, frames: int | None = None,
                cavs: int | None = None, scenario: str = "default") -> SynthConfig:
        """A named scenario (:data:`SCENARIOS`; ``default``: 4 sequences x 150 frames, 2 CAVs)
        with optional overrides. ``manoeuvres``: the default's sensors and traffic with more
        intersections and tighter bends (layouts 20 / 30 / 50 %, curve radius 40-150 m), more
        turning traffic (``turn_fraction`` 0.6) that slows for bends and turns
        (``turn_lateral_accel`` 3 m/s^2) and a quarter of the traffic braking hard once
        (``hard_brake_fraction`` 0.25, 4-7 m/s^2 for 1-3 s)."""
        if scenario not in SCENARIOS:
            raise ValueError(f"scenario must be one of {SCENARIOS} ({scenario!r})")
        base = SynthConfig()
        road, traffic = base.scene.road, base.scene.traffic
        if scenario == "manoeuvres":
            road = dataclasses.replace(road, layout_weights=(0.2, 0.3, 0.5),
                                       curve_radius=(40.0, 150.0))
            traffic = dataclasses.replace(traffic, turn_fraction=0.6, turn_lateral_accel=3.0,
                                          hard_brake_fraction=0.25)
        scene = dataclasses.replace(
            base.scene,
            frames=base.scene.frames if frames is None else frames,
            num_cavs=base.scene.num_cavs if cavs is None else cavs,
            road=road, traffic=traffic,
        )
        return dataclasses.replace(
            base, scene=scene, sequences=base.sequences if sequences is None else sequences)


@dataclass(frozen=True)
class SequenceData:
    """One sequence: labels, per-CAV detections (ego first) and what the files cannot hold.

    ``labels`` and ``detections[c]`` are exactly the tables the V2V4Real readers return for
    the written files; ``cav[c]`` adds noise std, BEV maps, targets, visibilities and local
    boxes aligned with the rows of ``detections[c]``; ``cav_pose (C, T, 4)`` the estimated
    poses, ``cav_pose_true (C, T, 4)`` the true ones; ``receiver_pose (T, 4)`` the receiver's
    world pose ``(x, y, z, yaw)`` in the files' axes (None when not known).
    """

    name: str
    num_frames: int
    labels: TrackTable
    detections: tuple[DetectionTable, ...]
    cav: tuple[CavDetections, ...]
    cav_pose: np.ndarray
    cav_pose_true: np.ndarray
    receiver_pose: np.ndarray | None = None

    @property
    def num_cavs(self) -> int:
        return len(self.detections)


@dataclass(frozen=True)
class Scenario:
    """A generated (or loaded) split: ``sequences`` named ``0000, 0001, ...``."""

    config: SynthConfig
    seed: int
    split: str
    sequences: tuple[SequenceData, ...]

    @property
    def seqmap(self) -> list[SeqMapEntry]:
        return [SeqMapEntry(s.name, 0, s.num_frames - 1) for s in self.sequences]

    @property
    def labels(self) -> dict[str, TrackTable]:
        """``{name: labels}``, as :func:`~trackenv.data.v2v4real.load_label_folder` returns."""
        return {s.name: s.labels for s in self.sequences}

    @property
    def detections(self) -> dict[str, list[DetectionTable]]:
        """``{name: [ego, cav1, ...]}``, as ``load_detection_folders`` returns."""
        return {s.name: list(s.detections) for s in self.sequences}

    @property
    def cav_names(self) -> list[str]:
        return cav_folder_names(self.config.scene.num_cavs)


def cav_folder_names(num_cavs: int) -> list[str]:
    """Detection folder of each CAV: ``ego``, ``1``, ``2``, ..."""
    return ["ego"] + [str(c) for c in range(1, num_cavs)]


def to_internal(box3d: np.ndarray) -> np.ndarray:
    """File order ``(h, w, l, x, y, z, ry)`` -> internal ``(x, y, z, ry, l, w, h)``."""
    return box3d[..., _INTERNAL_FROM_FILE]


def oracle_residuals(noise_std: np.ndarray, *, p0_default=1.0, velocity: bool = True
                     ) -> np.ndarray:
    """The true noise as the tracker's residuals: ``s = sigma_true - sqrt(P0_def)``.

    ``noise_std (..., 10)`` in state order; ``p0_default`` a scalar or ``(10,)`` diagonal of
    ``P0_def`` (``I`` for ``dmstrack``). The tracker then uses ``d = (sqrt(P0_def) + s)^2 =
    sigma_true^2``, i.e. ``R = diag(sigma_true[:7]^2)`` and ``P0 = diag(sigma_true^2)``. With
    ``velocity=False`` the velocity entries are 0 (``P0``'s velocity part stays the default).
    """
    noise_std = np.asarray(noise_std, dtype=np.float64)
    if noise_std.shape[-1] != NOISE_DIM:
        raise ValueError(f"noise_std must end in {NOISE_DIM} values, got shape {noise_std.shape}")
    s = noise_std - np.sqrt(np.broadcast_to(np.asarray(p0_default, dtype=np.float64),
                                            (NOISE_DIM,)))
    if not velocity:
        s[..., 7:] = 0.0
    return s


def oracle_rows(sequence: SequenceData, *, p0_default=1.0, velocity: bool = True
                ) -> np.ndarray:
    """Oracle residuals ``(N, 10)`` of one sequence, rows of its CAV tables concatenated in CAV
    order (the ``row`` numbering of :func:`trackenv.envs.track_data.pad_detections`)."""
    return np.concatenate([oracle_residuals(c.noise_std, p0_default=p0_default,
                                            velocity=velocity) for c in sequence.cav])


def oracle_residual_fn(scenario: Scenario, *, velocity: bool = True):
    """``residual_fn`` for :func:`trackenv.envs.rollout.run_batch` giving every detection its oracle
    residuals, for all sequences of ``scenario`` tracked as ONE batch in sequence-map order.

    It maps a frame's ``row (B, C, D)`` (-1: padding) to ``(B, C, D, 10)`` float64 residuals
    (zeros on padding).
    """
    import torch

    tables = [torch.from_numpy(oracle_rows(s, velocity=velocity)) for s in scenario.sequences]

    def residuals(frame) -> torch.Tensor:
        row = frame["row"]
        if row.shape[0] != len(tables):
            raise ValueError(f"the oracle covers a batch of {len(tables)} sequences, got "
                             f"{row.shape[0]} (track all sequences as one batch)")
        out = torch.zeros(tuple(row.shape) + (NOISE_DIM,), dtype=torch.float64)
        for b, table in enumerate(tables):
            valid = row[b] >= 0
            out[b][valid] = table[row[b][valid]]
        return out

    return residuals


# ----------------------------------------------------------------------------------------------
# Generation


def _split_code(split: str) -> int:
    if not split or not split.isidentifier():
        raise ValueError(f"split must be a name such as 'train' or 'test', got {split!r}")
    return zlib.crc32(split.encode("utf-8"))


def generate_sequence(config: SynthConfig, *, seed: int, split: str = "test", index: int = 0
                      ) -> SequenceData:
    """Sequence ``index`` of split ``split`` (its own random stream: ``[seed, split, index]``)."""
    if seed < 0:
        raise ValueError(f"seed must be >= 0, got {seed}")
    if index < 0:
        raise ValueError(f"index must be >= 0, got {index}")
    root = np.random.SeedSequence([seed, _split_code(split), index])
    world_seq, loc_seq, *cav_seqs = root.spawn(2 + config.scene.num_cavs)
    scene, sensor = config.scene, config.sensor
    world = simulate_world(np.random.default_rng(world_seq), scene,
                           sensor_range=sensor.range_max)
    t_count = world.num_frames
    pose_true = relative_poses(world, scene)
    errors, error_std = _localisation(np.random.default_rng(loc_seq), config.localisation,
                                      scene.num_cavs, t_count)
    boxes = ego_frame_boxes(world, scene)
    velocity = ego_frame_velocity(boxes)
    cav_out, seen = [], np.zeros((t_count, world.num_vehicles), dtype=bool)
    for c in range(scene.num_cavs):
        det, vis = observe(np.random.default_rng(cav_seqs[c]), world, c, scene, sensor,
                           pose_error=errors[c], pose_error_std=error_std[c],
                           true_pose=pose_true[c], velocity=velocity)
        cav_out.append(det)
        origin = world.xy[:, world.cav[c]]
        dist = np.hypot(*(world.xy - origin[:, None, :]).transpose(2, 0, 1))
        seen |= (vis >= config.label_min_visibility) & (dist <= config.label_range)
    pose_est = pose_true.copy()
    pose_est[..., :3] += errors[..., :3]
    pose_est[..., 3] += errors[..., 3]
    labels = _labels(config, world, boxes, seen)
    e_xy, e_h, e_yaw = sensor_origin(world, scene, int(world.cav[0]))
    return SequenceData(
        name=f"{index:04d}", num_frames=t_count, labels=labels,
        detections=tuple(_detection_table(d) for d in cav_out), cav=tuple(cav_out),
        cav_pose=np.round(pose_est, 6), cav_pose_true=np.round(pose_true, 6),
        receiver_pose=np.stack([e_xy[:, 0], e_h, e_xy[:, 1], e_yaw], axis=-1),
    )


def generate(config: SynthConfig = SynthConfig(), *, seed: int, split: str = "test"
             ) -> Scenario:
    """All ``config.sequences`` sequences of one split, in memory (nothing touches the disk).

    Splits differ by their random streams, so ``train`` and ``test`` of one seed are disjoint
    draws of the same distribution.
    """
    sequences = tuple(generate_sequence(config, seed=seed, split=split, index=i)
                      for i in range(config.sequences))
    return Scenario(config=config, seed=seed, split=split, sequences=sequences)


def _localisation(rng: np.random.Generator, loc: LocalisationConfig, num_cavs: int, frames: int
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Realised pose errors ``(C, T, 5)`` and their stds ``(C, 5)``; the ego has none."""
    std = np.zeros((num_cavs, 5))
    err = np.zeros((num_cavs, frames, 5))
    innovation = math.sqrt(1.0 - loc.corr ** 2)
    for c in range(1, num_cavs):
        t_std = rng.uniform(*loc.translation_std)
        yaw_std = math.radians(rng.uniform(*loc.yaw_std_deg))
        h_std = rng.uniform(*loc.height_std)
        pitch_std = math.radians(rng.uniform(*loc.pitch_std_deg))
        std[c] = (t_std, h_std, t_std, yaw_std, pitch_std)
        e = rng.standard_normal((frames, 5))
        for t in range(1, frames):
            e[t] = loc.corr * e[t - 1] + innovation * e[t]
        err[c] = e * std[c]
    return err, std


def _labels(config: SynthConfig, world, boxes: np.ndarray, seen: np.ndarray) -> TrackTable:
    """Vehicles (not the ego) inside the area that some CAV sees (``seen (T, V)``), sorted by
    frame then id."""
    x_max, z_max = config.scene.area
    keep = world.active & seen
    keep &= (np.abs(boxes[..., 0]) <= x_max) & (np.abs(boxes[..., 2]) <= z_max)
    keep[:, int(world.cav[0])] = False
    frame, vehicle = np.nonzero(keep)
    n = len(frame)
    box = np.round(boxes[frame, vehicle], 6)
    return TrackTable(
        frame=frame.astype(np.int64), track_id=vehicle.astype(np.int64),
        type=np.full(n, "Car", dtype=object), truncation=np.zeros(n), occlusion=np.zeros(n),
        alpha=np.zeros(n), box2d=np.zeros((n, 4)), box3d=box[:, _FILE_FROM_INTERNAL],
        score=np.full(n, -1.0),
    )


def _detection_table(det: CavDetections) -> DetectionTable:
    n = len(det)
    return DetectionTable(
        frame=det.frame.copy(), type=np.full(n, CAR_TYPE, dtype=np.int64),
        box2d=np.zeros((n, 4)), score=det.score.copy(),
        box3d=det.box[:, _FILE_FROM_INTERNAL].copy(), alpha=np.zeros(n),
    )


# ----------------------------------------------------------------------------------------------
# Files


def _write_npz(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """A ``.npz`` with fixed member timestamps (``np.savez`` stamps the current time)."""
    tmp = path.with_suffix(path.suffix + ".tmp")
    with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for name in sorted(arrays):
            info = zipfile.ZipInfo(f"{name}.npy", date_time=_ZIP_TIME)
            info.compress_type = zipfile.ZIP_DEFLATED
            buf = io.BytesIO()
            np.lib.format.write_array(buf, np.ascontiguousarray(arrays[name]),
                                      allow_pickle=False)
            zf.writestr(info, buf.getvalue())
    os.replace(tmp, path)


def _npz_arrays(seq: SequenceData, names: list[str]) -> dict[str, np.ndarray]:
    arrays = {"cav_pose": seq.cav_pose, "cav_pose_true": seq.cav_pose_true}
    for name, det in zip(names, seq.cav, strict=True):
        arrays[f"frame_{name}"] = det.frame
        arrays[f"noise_std_{name}"] = det.noise_std
        arrays[f"bev_{name}"] = det.bev
        arrays[f"target_{name}"] = det.target
        arrays[f"visibility_{name}"] = det.visibility
        arrays[f"box_local_{name}"] = det.box_local
    return arrays


def write_scenario(scenario: Scenario, out_dir) -> Path:
    """Write ``scenario`` in the V2V4Real layout under ``out_dir``; returns ``out_dir``."""
    out = Path(out_dir)
    split = scenario.split
    names = scenario.cav_names
    labels_dir = out / "labels" / split
    det_dir = out / "detections" / split
    for seq in scenario.sequences:
        write_tracking(labels_dir / f"{seq.name}.txt", seq.labels, with_score=False)
        for name, table in zip(names, seq.detections, strict=True):
            write_detections(det_dir / name / f"{seq.name}.txt", table)
        _write_npz(det_dir / f"{seq.name}.npz", _npz_arrays(seq, names))
        if seq.receiver_pose is not None:
            write_pose_file(out / "poses" / split / f"{seq.name}.txt", range(seq.num_frames),
                            seq.receiver_pose)
            write_oxts(out / "oxts" / split / f"{seq.name}.txt", seq.receiver_pose, "v2v4real")
    write_seqmap(labels_dir / "seqmap.txt", scenario.seqmap)
    meta = {"seed": scenario.seed, "split": split, "config": to_dict(scenario.config)}
    (det_dir / _CONFIG_FILE).write_text(yaml.safe_dump(meta, sort_keys=False), encoding="utf-8")
    return out


def load_scenario(data_dir, *, split: str = "test") -> Scenario:
    """Read a split written by :func:`write_scenario` back into a :class:`Scenario`."""
    root = Path(data_dir)
    det_dir = root / "detections" / split
    meta_path = det_dir / _CONFIG_FILE
    if not meta_path.is_file():
        raise DataFormatError(meta_path, None, "not a synthetic split (file not found)")
    meta = yaml.safe_load(meta_path.read_text(encoding="utf-8"))
    config = from_dict(SynthConfig, meta["config"], where=str(meta_path))
    seqmap = read_seqmap(root / "labels" / split / "seqmap.txt")
    names = cav_folder_names(config.scene.num_cavs)
    labels = load_label_folder(root / "labels" / split, seqmap)
    dets = load_detection_folders([det_dir / n for n in names], seqmap)
    sequences = []
    for entry in seqmap:
        npz_path = det_dir / f"{entry.name}.npz"
        if not npz_path.is_file():
            raise DataFormatError(npz_path, None, "file not found")
        with np.load(npz_path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
        cav = []
        for name, table in zip(names, dets[entry.name], strict=True):
            frame = arrays.get(f"frame_{name}")
            if frame is None or not np.array_equal(frame, table.frame):
                raise DataFormatError(npz_path, None, f"rows of CAV {name!r} do not match "
                                      f"{det_dir / name / (entry.name + '.txt')}")
            cav.append(CavDetections(
                frame=table.frame, box=to_internal(table.box3d),
                box_local=arrays[f"box_local_{name}"], score=table.score,
                noise_std=arrays[f"noise_std_{name}"], target=arrays[f"target_{name}"],
                visibility=arrays[f"visibility_{name}"], bev=arrays[f"bev_{name}"],
            ))
        sequences.append(SequenceData(
            name=entry.name, num_frames=entry.num_frames, labels=labels[entry.name],
            detections=tuple(dets[entry.name]), cav=tuple(cav),
            cav_pose=arrays["cav_pose"], cav_pose_true=arrays["cav_pose_true"],
        ))
    return Scenario(config=config, seed=int(meta["seed"]), split=split,
                    sequences=tuple(sequences))
