"""The learned paths against the plain tracker (issue 30): each path's speed as a ratio to the
plain tracker's, measured in the same run (the cases interleaved, best of ``--repeats``), and
the 20,000-box frame probe.

    python -m bench.policy_speed --data-root ../shared/data/v2v4real --split train

Rows, each beside ``trackenv track --preset dmstrack`` on the same detections (the command's
``tracking: ... frames/s``: the data loaded beforehand):

- ``trackenv track --preset dmstrack --policy checkpoints/v2v4real_ppo.pt``;
- ``... --policy checkpoints/v2v4real_link_ppo.pt --latency-ms 200 --packet-loss 0.3``;
- ``trackenv track --config configs/strict_v2v4real.yaml`` with and without ``--policy
  checkpoints/v2v4real_lifecycle_ppo.pt``;
- the gym env with ``track_actions=True`` against the plain gym env, and the plain gym env
  against the tracker (steps/s, random actions drawn beforehand);
- ``rollout_tracks`` with life-cycle actions (a pass-through policy) against without.

The probe: one sequence tracked as it is and with ``--probe-boxes`` extra boxes (far apart,
low score) in its middle frame, by the plain tracker and by the PPO policy; it prints, for
both, the time of reading the files and the first frame, of the other frames, of the big frame,
and the mean time of the frames after the big frame's tracks are gone (``max_age`` frames
later): with padding per frame and the bank shrunk after the crowd, the last matches. The
probe's files go to a temporary folder, removed after; nothing else is written.

Torch threads are the machine's default (``--threads N`` sets them for the whole run). The
issue's table is on the V2V4Real ``test`` split: reading it is a test-split read (log it in
docs/honesty-log.md); ``train`` (the default here) chooses nothing either.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import re
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from trackenv import cli
from trackenv.commands.track import config_for
from trackenv.data.v2v4real import (
    DetectionTable,
    read_detections,
    read_seqmap,
    write_detections,
    write_seqmap,
)
from trackenv.envs import functional as core
from trackenv.envs.tracking_runs import track_sequences
from trackenv.policy.actors import load_actor
from trackenv.tracker import TrackerConfig

REPO = Path(__file__).resolve().parents[1]
PLAIN = ["--preset", "dmstrack"]
CASES = {  # name -> the track command's options beyond --detections / --out
    "track --policy v2v4real_ppo.pt": PLAIN + ["--policy", "checkpoints/v2v4real_ppo.pt"],
    "track --policy v2v4real_link_ppo.pt --latency-ms 200 --packet-loss 0.3": PLAIN + [
        "--policy", "checkpoints/v2v4real_link_ppo.pt", "--latency-ms", "200",
        "--packet-loss", "0.3"],
    "track --config strict_v2v4real.yaml --policy v2v4real_lifecycle_ppo.pt": [
        "--config", "configs/strict_v2v4real.yaml", "--policy",
        "checkpoints/v2v4real_lifecycle_ppo.pt"],
    "track --config strict_v2v4real.yaml (no policy)": ["--config",
                                                        "configs/strict_v2v4real.yaml"],
}
_RATE = re.compile(r"^tracking: ([0-9.]+) frames/s", re.M)


def track_rate(options: list[str], folders: list[Path], out: Path) -> float:
    """``tracking`` frames/s of one ``trackenv track`` run (in this process)."""
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        code = cli.main(["track", *options, "--detections", *map(str, folders), "--out",
                         str(out)])
    if code != 0:
        raise SystemExit(f"trackenv track {' '.join(options)} exited {code}")
    return float(_RATE.search(printed.getvalue()).group(1))


def _interleaved(cases: dict, repeats: int) -> dict[str, float]:
    best: dict[str, float] = {}
    for _ in range(repeats):
        for name, fn in cases.items():
            best[name] = max(best.get(name, 0.0), fn())
    return best


def _ratio_rows(best: dict[str, float], base: str, names, unit: str) -> None:
    for name in names:
        print(f"| {name} | {best[name]:.1f} {unit} | {best[base]:.1f} | "
              f"**{best[name] / best[base]:.2f}x** |")


def track_rows(root: Path, split: str, repeats: int, tmp: Path, sequences: int | None
               ) -> float:
    """The ``track`` rows (the split's first ``sequences``, None: all); returns the plain
    tracker's frames/s."""
    folders = [root / "detections" / "pointpillars" / split / c for c in ("ego", "1")]
    entries = read_seqmap(root / "labels" / split / "seqmap.txt")[:sequences]
    write_seqmap(tmp / "seqmap.txt", entries)
    seqmap = ["--seqmap", str(tmp / "seqmap.txt")]
    out = tmp / "out"
    cases = {"track --preset dmstrack (plain)": lambda: track_rate(PLAIN + seqmap, folders, out)}
    cases.update({name: (lambda o=o: track_rate(o + seqmap, folders, out))
                  for name, o in CASES.items()})
    best = _interleaved(cases, repeats)
    print("| path | speed | plain tracker | ratio |\n|---|---|---|---|")
    _ratio_rows(best, "track --preset dmstrack (plain)", CASES, "frames/s")
    return best["track --preset dmstrack (plain)"]


def env_rows(root: Path, split: str, repeats: int, steps: int, tracker_rate: float) -> None:
    from bench.lifecycle_speed import _gym_rate, _rollout_rate

    data = core.load_data(data_root=str(root), split=split)
    env_data = core.env_data(data, core.EnvConfig())
    best = _interleaved({
        "gym env": lambda: _gym_rate(data, False, steps),
        "gym env track_actions=True": lambda: _gym_rate(data, True, steps),
        "rollout_tracks": lambda: _rollout_rate(env_data, False),
        "rollout_tracks with life-cycle actions": lambda: _rollout_rate(env_data, True),
    }, repeats)
    _ratio_rows(best, "gym env", ["gym env track_actions=True"], "steps/s")
    print(f"| gym env vs the plain tracker (above) | {best['gym env']:.1f} steps/s | "
          f"{tracker_rate:.1f} | **{best['gym env'] / tracker_rate:.2f}x** |")
    _ratio_rows(best, "rollout_tracks", ["rollout_tracks with life-cycle actions"], "frames/s")


def _probe_files(root: Path, split: str, folder: Path, boxes: int) -> tuple[list[Path], list]:
    """One sequence's detection files with ``boxes`` extra boxes in the receiver's middle
    frame (a grid 20 m apart, score 0.01), and its one-line sequence map."""
    entry = read_seqmap(root / "labels" / split / "seqmap.txt")[0]
    folders = []
    for cav in ("ego", "1"):
        table = read_detections(root / "detections" / "pointpillars" / split / cav /
                                f"{entry.name}.txt")
        if cav == "ego":
            side = int(np.ceil(np.sqrt(boxes)))
            grid = np.stack(np.meshgrid(np.arange(side), np.arange(side)), -1).reshape(-1, 2)
            xz = (grid[:boxes] - side / 2) * 20.0 + 5000.0  # far from every real box
            n = len(xz)
            box3d = np.column_stack([np.full((n, 3), [1.5, 1.8, 4.2]), xz[:, 0],
                                     np.full(n, -1.5), xz[:, 1], np.zeros(n)])
            big = DetectionTable(frame=np.full(n, entry.first + entry.num_frames // 2),
                                 type=np.full(n, table.type[0]), box2d=np.zeros((n, 4)),
                                 score=np.full(n, 0.01), box3d=box3d, alpha=np.zeros(n))
            order = np.argsort(np.concatenate([table.frame, big.frame]), kind="stable")
            table = DetectionTable(*(np.concatenate([getattr(table, f), getattr(big, f)])[order]
                                     for f in ("frame", "type", "box2d", "score", "box3d",
                                               "alpha")))
        write_detections(folder / cav / f"{entry.name}.txt", table)
        folders.append(folder / cav)
    write_seqmap(folder / "seqmap.txt", [entry])
    return folders, [entry]


def _frame_times(folders, seqmap, policy) -> np.ndarray:
    """Seconds per frame of one run (``progress`` after each frame; the first includes reading
    and padding the files)."""
    stamps = [time.perf_counter()]
    config = config_for(TrackerConfig.preset("dmstrack"), policy)  # as trackenv track runs it
    track_sequences(folders, seqmap, config, batch=False, policy=policy,
                    progress=lambda _: stamps.append(time.perf_counter()))
    return np.diff(stamps)


def probe(root: Path, split: str, boxes: int) -> None:
    entry = read_seqmap(root / "labels" / split / "seqmap.txt")[0]
    folders = [root / "detections" / "pointpillars" / split / c for c in ("ego", "1")]
    big_t = entry.num_frames // 2
    after = slice(big_t + TrackerConfig.preset("dmstrack").max_age + 2, None)
    policy = load_actor(REPO / "checkpoints" / "v2v4real_ppo.pt", factory=False)
    print(f"\nprobe: sequence {entry.name} ({entry.num_frames} frames), {boxes} extra boxes in"
          f" frame {big_t}\n| run | reading + first frame s | other frames s | big frame s |"
          " per frame after it, ms |\n|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        probe_folders, seqmap = _probe_files(root, split, Path(tmp), boxes)
        for name, pol in (("plain", None), ("ppo", policy)):
            for label, dirs in (("as it is", folders), (f"+{boxes} boxes", probe_folders)):
                times = _frame_times(dirs, seqmap, pol)
                print(f"| {name}, {label} | {times[0]:.2f} | {times[1:].sum():.2f} | "
                      f"{times[big_t]:.3f} | {1e3 * times[after].mean():.2f} |")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data-root", type=Path,
                        default=REPO.parent / "shared" / "data" / "v2v4real")
    parser.add_argument("--split", default="train")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--steps", type=int, default=300, help="gym steps per measurement")
    parser.add_argument("--sequences", type=int, default=None,
                        help="the track rows on the split's first N sequences (default all)")
    parser.add_argument("--probe-boxes", type=int, default=20_000)
    parser.add_argument("--threads", type=int, default=None,
                        help="torch threads for the whole run (default: as the machine gives)")
    parser.add_argument("--skip", nargs="*", default=(), choices=("track", "env", "probe"))
    args = parser.parse_args(argv)
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    print(f"torch threads: {torch.get_num_threads()}, split {args.split}")
    tracker_rate = None
    with tempfile.TemporaryDirectory() as tmp:
        if "track" not in args.skip:
            tracker_rate = track_rows(args.data_root, args.split, args.repeats, Path(tmp),
                                      args.sequences)
    if "env" not in args.skip:
        if tracker_rate is None:
            raise SystemExit("the env rows compare with the track rows' plain tracker")
        env_rows(args.data_root, args.split, args.repeats, args.steps, tracker_rate)
    if "probe" not in args.skip:
        probe(args.data_root, args.split, args.probe_boxes)
    return 0


if __name__ == "__main__":
    sys.exit(main())
