"""``trackenv synth``: write a seeded synthetic cooperative-driving data set (V2V4Real layout).

The data set is written into a fresh folder swapped in at the end
(:func:`trackenv.commands.output_folders.atomic_folder`, with the manifest ``trackenv-run.json``
of every file): an interrupted run leaves the previous data set as it was; the splits an existing
data set has and this run does not write are kept. ``--out`` must be new, empty or a data set
``trackenv synth`` wrote (its manifest and nothing else): real ``labels/`` and ``detections/``
are refused before any work.

A split is generated in memory before it is written; :func:`check_size` refuses up front a job
whose estimated peak memory (:func:`estimated_mb`, measured on the default scenario) exceeds
:data:`MAX_SPLIT_MB`, or more than :data:`MAX_CAVS` vehicles, with the largest ``--frames`` that
fits: split such a job into several data sets (other ``--seed``, fewer frames)."""

from __future__ import annotations

import argparse
import shutil
import time
from pathlib import Path

from trackenv.commands.output_folders import atomic_folder, check_out
from trackenv.data.synthetic import SCENARIOS, SPLITS, SynthConfig, generate, write_scenario

HELP = "generate a seeded synthetic cooperative-tracking data set in the V2V4Real layout"
SYNTH_FOLDERS = ("labels", "detections", "poses", "oxts")  # what trackenv synth writes
MAX_SPLIT_MB = 16_384.0  # estimated peak memory of one split (16 GiB)
MAX_CAVS = 64  # connected vehicles of a scene (the ego included)
# peak MB ~ (a + b C) F (1 + c (S - 1)): a per frame, b per frame and CAV, c the share of a
# sequence's peak each further finished sequence holds (measured: 1 sequence of 150 / 1200 / 2400
# frames x 2 CAVs 34 / 500 / 1340 MB, 150 x 32 CAVs 202 MB, 4 x 600 x 2 CAVs 382 MB)
_MB_PER_FRAME, _MB_PER_FRAME_CAV, _HELD_SHARE = 0.6, 0.035, 0.35


def estimated_mb(sequences: int, frames: int, cavs: int) -> float:
    """The estimated peak memory (MB) of generating one split (module docstring)."""
    return (_MB_PER_FRAME + _MB_PER_FRAME_CAV * cavs) * frames * (1 + _HELD_SHARE * (sequences - 1))


def check_size(config: SynthConfig) -> None:
    """Refuse, before anything is generated, a split beyond :data:`MAX_CAVS` or
    :data:`MAX_SPLIT_MB` (a one-line ``ValueError`` with the numbers and how to split the job)."""
    s, f, c = config.sequences, config.scene.frames, config.scene.num_cavs
    if c > MAX_CAVS:
        raise ValueError(f"--cavs {c}: at most {MAX_CAVS} connected vehicles per scene")
    mb = estimated_mb(s, f, c)
    if mb > MAX_SPLIT_MB:
        frames = int(MAX_SPLIT_MB / estimated_mb(s, 1, c))
        sequences = int(1 + (MAX_SPLIT_MB / estimated_mb(1, f, c) - 1) / _HELD_SHARE)
        fits = (f"--frames {frames} with --sequences {s}" if frames >= 1 else
                f"--sequences {sequences} with --frames {f}")
        raise ValueError(f"--sequences {s} --frames {f} --cavs {c}: an estimated"
                         f" {mb / 1024:.1f} GiB per split, above trackenv synth's bound of"
                         f" {MAX_SPLIT_MB / 1024:g} GiB; split the job: at most {fits}, in"
                         " several data sets (other --seed, other --out)")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", required=True, help="output folder (labels/, detections/)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    parser.add_argument("--sequences", type=int, default=None,
                        help="sequences per split (default 4)")
    parser.add_argument("--frames", type=int, default=None,
                        help="frames per sequence at 10 Hz (default 150)")
    parser.add_argument("--cavs", type=int, default=None,
                        help="connected vehicles, the ego included (default 2)")
    parser.add_argument("--scenario", choices=SCENARIOS, default="default",
                        help="default, or manoeuvres: more turns and bends, traffic slowing for"
                             " them and braking hard (trackenv.data.synthetic.SCENARIOS)")
    parser.add_argument("--splits", default=",".join(SPLITS),
                        help=f"comma-separated splits to write (default {','.join(SPLITS)})")


def run(args: argparse.Namespace) -> int:
    splits = [s.strip() for s in args.splits.split(",") if s.strip()]
    if not splits:
        raise ValueError(f"--splits names no split ({args.splits!r})")
    out = check_out(args.out, command="synth")
    config = SynthConfig.default(sequences=args.sequences, frames=args.frames, cavs=args.cavs,
                                 scenario=args.scenario)
    check_size(config)
    with atomic_folder(out, command="synth") as tmp:
        _keep_other_splits(out, tmp, splits)
        for split in splits:
            start = time.perf_counter()
            scenario = generate(config, seed=args.seed, split=split)
            write_scenario(scenario, tmp)
            frames = sum(s.num_frames for s in scenario.sequences)
            labels = sum(len(s.labels) for s in scenario.sequences)
            dets = [sum(len(s.detections[c]) for s in scenario.sequences)
                    for c in range(config.scene.num_cavs)]
            per_cav = ", ".join(f"{n} {k}" for n, k in zip(dets, scenario.cav_names, strict=True))
            print(f"{split}: {len(scenario.sequences)} sequences, {frames} frames, {labels} labels,"
                  f" detections {per_cav} ({time.perf_counter() - start:.1f} s) -> {args.out}")
    return 0


def _keep_other_splits(out: Path, tmp: Path, splits: list[str]) -> None:
    """Copy the splits of an existing data set ``out`` that this run does not write into ``tmp``
    (each split is whole: its own ``synth.yaml``, labels, detections and receiver poses)."""
    for sub in SYNTH_FOLDERS:
        folder = out / sub
        for split_dir in sorted(folder.iterdir()) if folder.is_dir() else ():
            if split_dir.name not in splits:
                shutil.copytree(split_dir, tmp / sub / split_dir.name, symlinks=True)
