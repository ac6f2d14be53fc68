"""Diff tracking results box by box against the reference tracks.

    .venv/bin/python -m bench.diff_reference OURS_DIR REFERENCE_DIR [--tol 1e-4] [--show 10]

Per sequence, ids are mapped ours -> reference: both trackers write a frame's boxes in reverse
creation order, so the i-th box of a frame is paired with the i-th box of the same frame when
the counts agree, and each id pairing seen that way is recorded; the mapping must be one-to-one
(a conflict is reported). Lines are then matched by (frame, mapped id) and a match agrees when
the 7 box values and the score differ by at most ``tol``. Printed: boxes in each, matched,
agreeing, and the share of reference boxes that agree.
"""

from __future__ import annotations

import argparse
import sys
from collections import Counter, defaultdict
from pathlib import Path

import numpy as np

from trackenv.data.v2v4real import read_tracking


def _frames(table):
    groups = defaultdict(list)
    for i, f in enumerate(table.frame.tolist()):
        groups[f].append(i)
    return groups


def id_mapping(ours, ref) -> tuple[dict[int, int], int]:
    """Ours -> reference ids from position-aligned frames; returns (mapping, conflicts)."""
    votes: dict[int, Counter] = defaultdict(Counter)
    fo, fr = _frames(ours), _frames(ref)
    for f, rows_r in fr.items():
        rows_o = fo.get(f, [])
        if len(rows_o) != len(rows_r):
            continue
        for io, ir in zip(rows_o, rows_r, strict=True):
            votes[int(ours.track_id[io])][int(ref.track_id[ir])] += 1
    mapping = {o: c.most_common(1)[0][0] for o, c in votes.items()}
    conflicts = len(mapping) - len(set(mapping.values()))
    conflicts += sum(len(c) - 1 for c in votes.values())
    return mapping, conflicts


def diff_sequence(ours, ref, tol: float):
    """Counts ``(n_ref, n_ours, matched, agree, conflicts, bad_examples)`` of one sequence."""
    mapping, conflicts = id_mapping(ours, ref)
    key_r = {(int(f), int(i)): k for k, (f, i) in enumerate(zip(ref.frame, ref.track_id,
                                                                strict=True))}
    matched = agree = 0
    bad = []
    for k, (f, i) in enumerate(zip(ours.frame, ours.track_id, strict=True)):
        mapped = mapping.get(int(i))
        kr = key_r.get((int(f), mapped)) if mapped is not None else None
        if kr is None:
            bad.append((int(f), int(i), "no reference line"))
            continue
        matched += 1
        va = np.r_[ours.box3d[k], ours.score[k]]
        vb = np.r_[ref.box3d[kr], ref.score[kr]]
        err = float(np.abs(va - vb).max())
        if err <= tol:
            agree += 1
        else:
            bad.append((int(f), int(i), f"max abs diff {err:.3g}"))
    return len(ref), len(ours), matched, agree, conflicts, bad


def diff_folders(ours_dir, ref_dir, *, tol: float = 1e-4, show: int = 10, out=sys.stdout):
    """Diff every ``NNNN.txt`` of ``ref_dir``; returns the share of reference boxes that agree."""
    totals = np.zeros(5, dtype=np.int64)
    for ref_path in sorted(Path(ref_dir).glob("*.txt")):
        ours = read_tracking(Path(ours_dir) / ref_path.name)
        ref = read_tracking(ref_path)
        n_ref, n_ours, matched, agree, conflicts, bad = diff_sequence(ours, ref, tol)
        totals += (n_ref, n_ours, matched, agree, conflicts)
        print(f"{ref_path.stem}: ref {n_ref} ours {n_ours} matched {matched} agree {agree}"
              f" id-conflicts {conflicts}", file=out)
        for f, i, why in bad[:show]:
            print(f"    frame {f} id {i}: {why}", file=out)
    n_ref, n_ours, matched, agree, conflicts = totals.tolist()
    share = agree / n_ref if n_ref else 1.0
    print(f"TOTAL: ref {n_ref} ours {n_ours} matched {matched} agree {agree} ({100 * share:.4f}%"
          f" of reference boxes) id-conflicts {conflicts}", file=out)
    return share


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("ours")
    parser.add_argument("reference")
    parser.add_argument("--tol", type=float, default=1e-4)
    parser.add_argument("--show", type=int, default=10, help="disagreements shown per sequence")
    args = parser.parse_args(argv)
    diff_folders(args.ours, args.reference, tol=args.tol, show=args.show)
    return 0


if __name__ == "__main__":
    sys.exit(main())
