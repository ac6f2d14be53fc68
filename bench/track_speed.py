"""Tracking speed on the V2V4Real test split (not a test: timings are noisy on a shared machine).

    .venv/bin/python -m bench.track_speed [--data ../shared/data/v2v4real] [--repeat 3]
                                          [--presets dmstrack ab3dmot]

For each preset (``dmstrack``: PointPillars ego + CAV 1; ``ab3dmot``: CoBEVT) it reports
frames/s of

- tracking only (detections loaded and padded beforehand), one sequence at a time;
- tracking only, all sequences as one batch (aggregate frames/s);
- the whole process (load the files, track, write the result files), both ways;
- the ``trackenv track`` command in a fresh interpreter (imports included), one sequence at a
  time.

Wall-clock and CPU time (``time.process_time``) are both printed, best and median of
``--repeat`` runs: other processes on the machine inflate wall time.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from trackenv.commands.track import track_to_folder
from trackenv.data.v2v4real import load_detection_folders, read_seqmap
from trackenv.envs import rollout as sequence
from trackenv.envs import track_data as padded
from trackenv.tracker import TrackerConfig

REPO = Path(__file__).resolve().parents[1]
INPUTS = {
    "dmstrack": ["detections/pointpillars/test/ego", "detections/pointpillars/test/1"],
    "ab3dmot": ["detections/cobevt/test"],
}


def _timed(fn):
    wall, cpu = time.perf_counter(), time.process_time()
    fn()
    return time.perf_counter() - wall, time.process_time() - cpu


def _report(label: str, frames: int, times) -> None:
    walls = [w for w, _ in times]
    cpus = [c for _, c in times]
    print(f"  {label:<44} {frames / min(walls):8.1f} frames/s wall (median"
          f" {frames / statistics.median(walls):7.1f}), {frames / min(cpus):8.1f} frames/s CPU")


def bench(data: Path, preset: str, repeat: int) -> None:
    folders = [data / f for f in INPUTS[preset]]
    seqmap = read_seqmap(data / "labels" / "test" / "seqmap.txt")
    config = TrackerConfig.preset(preset)
    frames = sum(e.num_frames for e in seqmap)
    loaded = load_detection_folders(folders, seqmap)
    sequences = [(e, loaded[e.name]) for e in seqmap]
    singles = [padded.pad_detections([s]) for s in sequences]
    together = padded.pad_detections(sequences)
    print(f"{preset}: {len(seqmap)} sequences, {frames} frames, {len(folders)} CAV(s)")

    def one_at_a_time():
        for b in singles:
            sequence.run_batch(b, config)

    _report("tracking only, one sequence at a time", frames,
            [_timed(one_at_a_time) for _ in range(repeat)])
    _report(f"tracking only, {len(seqmap)} sequences as one batch", frames,
            [_timed(lambda: sequence.run_batch(together, config)) for _ in range(repeat)])
    with tempfile.TemporaryDirectory() as out:
        for batch in (False, True):
            label = f"whole process (load, track, write), batch={batch}"
            _report(label, frames, [_timed(lambda b=batch: track_to_folder(
                folders, out, config, seqmap, batch=b, progress=False)) for _ in range(repeat)])
        command = [sys.executable, "-m", "trackenv", "track", "--preset", preset, "--out", out,
                   "--detections", *map(str, folders)]
        wall = time.perf_counter()
        subprocess.run(command, check=True, capture_output=True, cwd=REPO)
        wall = time.perf_counter() - wall
        print(f"  {'trackenv track (fresh interpreter)':<44} {frames / wall:8.1f} frames/s wall"
              f" ({wall:.2f} s)")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=REPO.parent / "shared" / "data" / "v2v4real")
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--presets", nargs="+", choices=sorted(INPUTS), default=["dmstrack",
                                                                              "ab3dmot"])
    args = parser.parse_args(argv)
    for preset in args.presets:
        bench(args.data, preset, args.repeat)
    return 0


if __name__ == "__main__":
    sys.exit(main())
