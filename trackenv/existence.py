"""The existence-model checkpoint (JSON) that ``learners/existence.py`` writes and
``trackenv track --config`` reads (the ``existence:`` key of a run config).

Fields: ``format`` (:data:`FORMAT`), ``features`` (:data:`trackenv.tracker.EXISTENCE_FEATURES`
at fitting time), ``hidden`` widths, ``params`` (the flat layout of
:func:`trackenv.tracker.existence_probability`), ``tracker`` (the preset and overrides it was
fitted behind) and ``fit`` (what it was fitted on, held-out scores).
"""

from __future__ import annotations

import json
from pathlib import Path

from trackenv.tracker import EXISTENCE_FEATURES, existence_param_count

__all__ = ["FORMAT", "load_existence"]

FORMAT = "trackenv-existence-1"


def load_existence(path) -> tuple[tuple[float, ...], tuple[int, ...]]:
    """``(params, hidden)`` of an existence checkpoint; errors name the file and the field."""
    path = Path(path)
    try:
        payload = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"{path}: not a readable existence checkpoint ({exc})") from None
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise ValueError(f"{path}: not a {FORMAT} checkpoint (format"
                         f" {payload.get('format') if isinstance(payload, dict) else None!r})")
    if tuple(payload.get("features", ())) != EXISTENCE_FEATURES:
        raise ValueError(f"{path}: features {payload.get('features')} differ from this"
                         f" trackenv's {list(EXISTENCE_FEATURES)}")
    hidden = tuple(payload.get("hidden", ()))
    params = tuple(payload.get("params", ()))
    if len(params) != existence_param_count(hidden):
        raise ValueError(f"{path}: params has {len(params)} values, hidden {list(hidden)} needs"
                         f" {existence_param_count(hidden)}")
    return params, hidden
