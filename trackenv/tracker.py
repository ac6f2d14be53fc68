"""The batched track bank of AB3DMOT / DMSTrack and its frame step (torch in, torch out).

One call of :func:`step` processes one frame of ``B`` independent environments (sequences) with
``C`` CAVs each (CAV 0 is the receiver; ``C = 1`` is single-sensor AB3DMOT) exactly as
``docs/tracker-spec.md`` describes: ``frame_count += 1``; predict every track; for CAV
``0 .. C-1`` in order: associate its detections with the tracks as they stand (including
tracks born from an earlier CAV of this frame), update the matched tracks, create one track per
unmatched detection; then the output rule; then deaths.

State: a :class:`~tensordict.TensorDict` with batch size ``[B]`` of padded tensors over ``K``
track slots (``K`` grows when needed, see :class:`TrackerConfig`):

| key | shape | meaning |
|---|---|---|
| ``x`` | ``(B, K, 10)`` | state ``(x, y, z, ry, l, w, h, vx, vy, vz)`` |
| ``P`` | ``(B, K, 10, 10)`` | covariance |
| ``alive`` | ``(B, K)`` bool | slot holds a track |
| ``track_id`` | ``(B, K)`` int64 | id (``first_id`` + creation index); -1 in empty slots |
| ``order`` | ``(B, K)`` int64 | creation index within the environment; -1 in empty slots |
| ``hits``, ``age``, ``since_update`` | ``(B, K)`` int64 | AB3DMOT's counters |
| ``cavs`` | ``(B, K)`` int64 | bit ``c`` set once CAV ``c`` has matched the track |
| ``score`` | ``(B, K)`` | confidence: the last / mean / max matched detection score
(``score_mode``) |
| ``frame_count`` | ``(B,)`` int64 | frames seen |
| ``next_id`` | ``(B,)`` int64 | id of the next new track |
| ``slot_end`` | ``(B,)`` int64 | first never-used slot (births append here) |
| ``extra`` | ``(B, K, ...)`` | optional: the last matched detection's ``step(extra=)`` values |

Live tracks sit in slots ordered by creation (births append at ``slot_end``; a full bank is
compacted, order kept, and grows or raises): association sees tracks in creation order, as
AB3DMOT's list. The covariance keeps the constant-velocity structure (diagonal ``Q``, ``R``,
``P0``), so the filter runs on its 16 non-zero entries (:func:`trackenv.kalman.update_cv`).

Differentiable with respect to ``residuals`` (DMSTrack's learned covariances) and the boxes:
association indices are computed without gradients, every tensor in the graph is written out
of place (``torch.where``, ``index_put``, ``scatter``, gathers). Without gradients the step
runs on numpy arrays, its predict / update / birth as compiled loops (faster; bitwise-identical
numbers) and returns tensors over them; :func:`trackenv.sequence.run_batch` drives that path
directly, without a TensorDict per frame.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numba
import numpy as np
import torch

from trackenv import association, geometry, kalman

if TYPE_CHECKING:
    from tensordict import TensorDict

__all__ = [
    "TrackerConfig", "init_state", "step", "tracking_loss", "track_terms", "TRACK_TERMS",
    "live_boxes", "EXISTENCE_FEATURES", "existence_features", "existence_probability",
    "existence_param_count",
]

_DTYPES = {"float32": torch.float32, "float64": torch.float64}
_ON_FULL = ("grow", "raise")

# integer fields packed side by side inside a step:
# (track_id, order, hits, age, since_update, cavs)
_INT_KEYS = ("track_id", "order", "hits", "age", "since_update", "cavs")
_ID, _ORDER, _HITS, _AGE, _SINCE, _CAVS = range(len(_INT_KEYS))
_HIT_MUL = torch.tensor([1, 1, 1, 1, 0, 1])  # an update keeps id/order/age/cavs, zeroes since
_HIT_ADD = torch.tensor([0, 0, 1, 0, 0, 0])  # ... and adds a hit
_PREDICT_ADD = torch.tensor([0, 0, 0, 1, 1, 0])  # a prediction ages the track
SCORE_MODES = ("last", "mean", "max")
_N_FLOAT = kalman.DIM_X + kalman.N_PACKED + 1  # x (10), packed P (16), score (1)
_X, _PC, _SCORE = slice(0, 10), slice(10, 26), 26
_YAW = 3
EXISTENCE_FEATURES = (
    "confidence", "log_hits", "log_age", "match_rate", "coasting", "multi_cav", "receiver",
    "range", "near_older", "bottom_y", "length", "width", "height", "speed",
)
_RANGE_SCALE = 100.0  # m: range feature in units of the labelled area's size
_NEAR_SCALE = 1.0  # m: near_older = max exp(-d^2 / (2 s^2)) over older live tracks


def _positive_tuple(name: str, values, length: int) -> tuple[float, ...]:
    values = tuple(float(v) for v in values)
    if len(values) != length:
        raise ValueError(f"TrackerConfig.{name} needs {length} values, got {len(values)}")
    if not all(math.isfinite(v) and v > 0 for v in values):
        raise ValueError(f"TrackerConfig.{name} must be finite and > 0 ({values})")
    return values


@dataclass(frozen=True)
class TrackerConfig:
    """Every constant of the tracker; presets :meth:`preset` ``"ab3dmot"`` and ``"dmstrack"``.

    Covariances are diagonals: ``q_diag`` (Q, 10), ``p0_diag`` (default initial P, 10),
    ``r_diag`` (default R, 7). ``joseph``: Joseph-form covariance update (else ``(I - K H) P``).
    ``dtype``: ``"float64"`` or ``"float32"`` for the whole filter. ``metric``, ``algorithm``,
    ``threshold``: association (:mod:`trackenv.association`; distances are given as distances).
    ``min_hits``, ``max_age``: life cycle. ``capacity``: initial track slots per environment;
    ``on_full``: ``"grow"`` (double the slots) or ``"raise"`` when a frame's births do not fit.
    ``first_id``: id of an environment's first track. ``min_variance``: clamp of learned
    variances. ``affinity_dtype``: precision the affinity matrix is stored in before matching.

    False-positive controls (the defaults reproduce the published trackers): ``score_mode``, a
    track's confidence from its matched detection scores: ``"last"`` (AB3DMOT), ``"mean"``
    (running mean over its hits) or ``"max"``. ``birth_score``: an unmatched detection whose
    score is below it creates no track (low-score detections only extend tracks).
    ``single_cav_factor``: the output score is the confidence times this factor until a second
    CAV has matched the track (cross-CAV support). ``emit_coasting``: whether tracks not updated
    in this frame are output (with their prediction). ``birth_gap``: an unmatched detection whose
    ground-plane centre lies within this distance (m) of a live track creates no track
    (duplicate suppression: e.g. a second CAV's box of an object that failed the 3D association
    because of that CAV's pose error); 0 disables it. ``existence``: empty (off), or the
    flattened parameters of a learned existence model (:func:`existence_probability`, fitted by
    ``learners/existence.py``) with hidden layer widths ``existence_hidden`` (none: logistic
    regression): the output score becomes the probability that the track's box is a true
    positive given its :func:`existence_features`, before ``single_cav_factor``.
    """

    q_diag: tuple[float, ...] = (1.0,) * 7 + (0.01,) * 3
    p0_diag: tuple[float, ...] = (10.0,) * 7 + (10000.0,) * 3
    r_diag: tuple[float, ...] = (1.0,) * 7
    joseph: bool = True
    dtype: str = "float64"
    metric: str = "giou_3d"
    algorithm: str = "hungarian"
    threshold: float = -0.2
    min_hits: int = 3
    max_age: int = 2
    capacity: int = 64
    on_full: str = "grow"
    first_id: int = 1
    min_variance: float = 0.01
    affinity_dtype: str = "float32"
    score_mode: str = "last"
    birth_score: float = 0.0
    single_cav_factor: float = 1.0
    emit_coasting: bool = True
    birth_gap: float = 0.0
    existence: tuple[float, ...] = ()
    existence_hidden: tuple[int, ...] = ()

    def __post_init__(self):
        object.__setattr__(self, "q_diag", _positive_tuple("q_diag", self.q_diag, kalman.DIM_X))
        object.__setattr__(self, "p0_diag", _positive_tuple("p0_diag", self.p0_diag, kalman.DIM_X))
        object.__setattr__(self, "r_diag", _positive_tuple("r_diag", self.r_diag, kalman.DIM_Z))
        if self.dtype not in _DTYPES:
            raise ValueError(
                f"TrackerConfig.dtype must be one of {sorted(_DTYPES)} ({self.dtype!r})"
            )
        if self.affinity_dtype not in _DTYPES:
            raise ValueError(
                f"TrackerConfig.affinity_dtype must be one of {sorted(_DTYPES)}"
                f" ({self.affinity_dtype!r})"
            )
        if self.metric not in association.METRICS:
            raise ValueError(
                f"TrackerConfig.metric must be one of {association.METRICS} ({self.metric!r})"
            )
        if self.algorithm not in association.ALGORITHMS:
            raise ValueError(
                f"TrackerConfig.algorithm must be one of {association.ALGORITHMS}"
                f" ({self.algorithm!r})"
            )
        if not math.isfinite(self.threshold):
            raise ValueError(f"TrackerConfig.threshold must be finite ({self.threshold})")
        if self.metric in association.DISTANCE_METRICS and self.threshold <= 0:
            raise ValueError(
                f"TrackerConfig.threshold is a distance for metric {self.metric!r} and must be"
                f" > 0 ({self.threshold})"
            )
        if self.metric in association.OVERLAP_METRICS and not -1.0 <= self.threshold <= 1.0:
            raise ValueError(
                f"TrackerConfig.threshold of overlap metric {self.metric!r} must lie in"
                f" [-1, 1] ({self.threshold})"
            )
        for name, low in (("min_hits", 0), ("max_age", 1), ("capacity", 1)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise ValueError(f"TrackerConfig.{name} must be an integer >= {low} ({value!r})")
        if isinstance(self.first_id, bool) or not isinstance(self.first_id, int):
            raise ValueError(f"TrackerConfig.first_id must be an integer ({self.first_id!r})")
        # limits (issue 16): ids exact in int64 and float64, slots that fit memory, 1/var finite
        if not 0 <= self.first_id <= 2**53:
            raise ValueError(f"TrackerConfig.first_id must lie in 0..2**53 ({self.first_id})")
        if self.capacity > 100_000:
            raise ValueError(f"TrackerConfig.capacity must be <= 100000 ({self.capacity})")
        for name in ("q_diag", "p0_diag", "r_diag"):
            if not all(1e-9 <= v <= 1e9 for v in getattr(self, name)):
                raise ValueError(f"TrackerConfig.{name} must lie in [1e-9, 1e9] "
                                 f"({getattr(self, name)})")
        if self.on_full not in _ON_FULL:
            raise ValueError(f"TrackerConfig.on_full must be one of {_ON_FULL} ({self.on_full!r})")
        if not (math.isfinite(self.min_variance) and self.min_variance > 0):
            raise ValueError(f"TrackerConfig.min_variance must be > 0 ({self.min_variance})")
        if not isinstance(self.joseph, bool):
            raise ValueError(f"TrackerConfig.joseph must be a bool ({self.joseph!r})")
        if self.score_mode not in SCORE_MODES:
            raise ValueError(
                f"TrackerConfig.score_mode must be one of {SCORE_MODES} ({self.score_mode!r})"
            )
        if not math.isfinite(self.birth_score):
            raise ValueError(f"TrackerConfig.birth_score must be finite ({self.birth_score})")
        if not (math.isfinite(self.single_cav_factor) and self.single_cav_factor >= 0):
            raise ValueError(
                f"TrackerConfig.single_cav_factor must be finite and >= 0"
                f" ({self.single_cav_factor})"
            )
        existence = tuple(float(w) for w in self.existence)
        hidden = tuple(self.existence_hidden)
        object.__setattr__(self, "existence", existence)
        object.__setattr__(self, "existence_hidden", hidden)
        if not all(isinstance(h, int) and not isinstance(h, bool) and h > 0 for h in hidden):
            raise ValueError(f"TrackerConfig.existence_hidden must be positive ints ({hidden})")
        if existence and len(existence) != existence_param_count(hidden):
            raise ValueError(
                f"TrackerConfig.existence needs {existence_param_count(hidden)} parameters for"
                f" hidden layers {hidden}, got {len(existence)}"
            )
        if not all(math.isfinite(w) for w in existence):
            raise ValueError("TrackerConfig.existence parameters must be finite")
        if not (math.isfinite(self.birth_gap) and self.birth_gap >= 0):
            raise ValueError(f"TrackerConfig.birth_gap must be finite and >= 0 ({self.birth_gap})")
        if not isinstance(self.emit_coasting, bool):
            raise ValueError(
                f"TrackerConfig.emit_coasting must be a bool ({self.emit_coasting!r})"
            )

    @classmethod
    def preset(cls, name: str, **overrides) -> TrackerConfig:
        """``"ab3dmot"``: the CoBEVT / late-fusion baselines (float64, ``P0 = diag(10 x7,
        10000 x3)``, ``R = I7``, Joseph form). ``"dmstrack"``: the multi-sensor KF (float32,
        ``P0 = I10``, ``R = I7``, ``P = (I - K H) P``). Both: GIoU 3D, Hungarian, -0.2,
        ``min_hits = 3``, ``max_age = 2``, ``Q = diag(1 x7, 0.01 x3)``."""
        presets = {
            "ab3dmot": {},
            "dmstrack": {"p0_diag": (1.0,) * 10, "joseph": False, "dtype": "float32"},
        }
        if name not in presets:
            raise ValueError(f"unknown tracker preset {name!r}; expected one of {sorted(presets)}")
        return cls(**{**presets[name], **overrides})

    @classmethod
    def from_dict(cls, values: dict) -> TrackerConfig:
        """Build from a mapping (e.g. YAML); unknown keys are an error."""
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - names)
        if unknown:
            raise ValueError(f"unknown TrackerConfig fields {unknown}")
        return cls(**values)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    def replace(self, **changes) -> TrackerConfig:
        return dataclasses.replace(self, **changes)

    @property
    def torch_dtype(self) -> torch.dtype:
        return _DTYPES[self.dtype]


# ----------------------------------------------------------------------------- backends
#
# One implementation of the frame step runs on numpy arrays (inference: single-threaded, low
# per-operation overhead) or on torch tensors (when gradients are needed). Both do the same
# IEEE operations in the same order, so they give identical numbers; on numpy, predict, update
# and birth are compiled loops (section "compiled NumPy path").


class _NumpyBackend:
    is_torch = False

    @staticmethod
    def float_dtype(config):
        return np.float32 if config.dtype == "float32" else np.float64

    @staticmethod
    def cat(parts):
        return np.concatenate(parts, -1)

    @staticmethod
    def stack(parts):
        return np.stack(parts, -1)

    where = staticmethod(np.where)

    @staticmethod
    def index_put(a, index, values):
        out = a.copy()
        out[index] = values
        return out

    @staticmethod
    def broadcast_rows(v, m):
        return np.broadcast_to(v, (m,) + v.shape)

    @staticmethod
    def asarray(x, dtype=None):
        return np.asarray(x, dtype=dtype)

    @staticmethod
    def numpy(x):
        return x

    @staticmethod
    def zeros(shape, dtype):
        return np.zeros(shape, dtype=dtype)

    @staticmethod
    def gather_slots(x, perm):
        """``x (B, K, ...)`` reordered per environment by ``perm (B, K)``."""
        return x[np.arange(x.shape[0])[:, None], perm]


class _TorchBackend:
    is_torch = True

    @staticmethod
    def float_dtype(config):
        return config.torch_dtype

    @staticmethod
    def cat(parts):
        return torch.cat(parts, -1)

    @staticmethod
    def stack(parts):
        return torch.stack(parts, -1)

    where = staticmethod(torch.where)

    @staticmethod
    def index_put(a, index, values):
        return a.index_put(tuple(torch.as_tensor(i) for i in index),
                           torch.as_tensor(values, dtype=a.dtype))

    @staticmethod
    def broadcast_rows(v, m):
        return v.expand((m,) + tuple(v.shape))

    @staticmethod
    def asarray(x, dtype=None):
        return torch.as_tensor(x, dtype=dtype)

    @staticmethod
    def numpy(x):
        return x.detach().cpu().numpy()

    @staticmethod
    def zeros(shape, dtype):
        return torch.zeros(shape, dtype=dtype)

    @staticmethod
    def gather_slots(x, perm):
        return x[torch.arange(x.shape[0])[:, None], torch.as_tensor(perm)]


def _backend(torch_needed: bool):
    return _TorchBackend if torch_needed else _NumpyBackend


@dataclass(frozen=True)
class _Constants:
    q: object
    p0: object
    r: object
    hit_mul: object
    hit_add: object
    predict_add: object
    angles: np.ndarray  # (pi, 2 pi, pi / 2, 3 pi / 2, 1) in the filter's dtype (compiled path)


_CONSTANTS: dict = {}


def _constants(config: TrackerConfig, xp) -> _Constants:
    key = (config.dtype, config.q_diag, config.p0_diag, config.r_diag, xp.is_torch)
    if key not in _CONSTANTS:
        fdt = xp.float_dtype(config)
        _CONSTANTS[key] = _Constants(
            q=xp.asarray(config.q_diag, fdt), p0=xp.asarray(config.p0_diag, fdt),
            r=xp.asarray(config.r_diag, fdt), hit_mul=xp.asarray(_HIT_MUL.numpy()),
            hit_add=xp.asarray(_HIT_ADD.numpy()), predict_add=xp.asarray(_PREDICT_ADD.numpy()),
            angles=np.array([geometry.PI, geometry.TWO_PI, geometry.HALF_PI,
                             geometry.THREE_HALF_PI, 1.0], dtype=_NumpyBackend.float_dtype(config)),
        )
    return _CONSTANTS[key]


# ----------------------------------------------------------------------------- state


def _empty_rows(config: TrackerConfig, batch: int, slots: int, xp=_NumpyBackend):
    """Float, int and alive rows of empty slots: ``x = 0``, ``P = P0``, ids -1."""
    fl = np.zeros((batch, slots, _N_FLOAT), dtype=_NumpyBackend.float_dtype(config))
    fl[..., kalman.DIM_X:kalman.DIM_X * 2] = config.p0_diag
    it = np.zeros((batch, slots, len(_INT_KEYS)), dtype=np.int64)
    it[..., _ID] = -1
    it[..., _ORDER] = -1
    alive = np.zeros((batch, slots), dtype=bool)
    if xp.is_torch:
        return torch.from_numpy(fl), torch.from_numpy(it), torch.from_numpy(alive)
    return fl, it, alive


def _initial_arrays(batch_size: int, config: TrackerConfig, slots: int, xp) -> dict:
    fl, it, alive = _empty_rows(config, batch_size, slots, xp)
    counters = xp.zeros((batch_size,), np.int64 if not xp.is_torch else torch.int64)
    return {"fl": fl, "it": it, "alive": alive, "extra": {}, "frame_count": counters,
            "next_id": counters + config.first_id, "slot_end": counters + 0}


def init_state(batch_size: int, config: TrackerConfig, *,
               capacity: int | None = None) -> TensorDict:
    """A fresh tracker for ``batch_size`` environments: no tracks, ``frame_count = 0``."""
    if isinstance(batch_size, bool) or not isinstance(batch_size, int) or batch_size < 1:
        raise ValueError(f"batch_size must be a positive integer ({batch_size!r})")
    slots = config.capacity if capacity is None else capacity
    if isinstance(slots, bool) or not isinstance(slots, int) or slots < 1:
        raise ValueError(f"capacity must be a positive integer ({capacity!r})")
    return _to_state(_initial_arrays(batch_size, config, slots, _NumpyBackend), batch_size)


def _tensor(x):
    return x if isinstance(x, torch.Tensor) else torch.from_numpy(np.ascontiguousarray(x))


def _to_state(s: dict, batch: int) -> TensorDict:
    from tensordict import TensorDict  # here: it imports torch._dynamo, ~2 s the NumPy path skips

    fl, it = s["fl"], s["it"]
    source = {
        "x": _tensor(fl[..., _X]),
        "P": _tensor(kalman.unpack_covariance(fl[..., _PC])),
        "score": _tensor(fl[..., _SCORE]),
        "alive": _tensor(s["alive"]),
        "frame_count": _tensor(s["frame_count"]),
        "next_id": _tensor(s["next_id"]),
        "slot_end": _tensor(s["slot_end"]),
    }
    for i, key in enumerate(_INT_KEYS):
        source[key] = _tensor(it[..., i])
    if s["extra"]:
        source["extra"] = TensorDict({k: _tensor(v) for k, v in s["extra"].items()},
                                     batch_size=[batch, fl.shape[1]])
    return TensorDict(source, batch_size=[batch])


def _from_state(state: TensorDict, xp) -> dict:
    get = (lambda key: state[key]) if xp.is_torch else (lambda key: state[key].detach().numpy())
    fl = xp.cat([get("x"), kalman.pack_covariance(get("P")), get("score")[..., None]])
    it = xp.stack([get(key) for key in _INT_KEYS])
    extra = {}
    if "extra" in state.keys():
        extra = {k: (v if xp.is_torch else v.detach().numpy()) for k, v in state["extra"].items()}
    return {"fl": fl, "it": it, "alive": get("alive"), "extra": extra,
            "frame_count": get("frame_count"), "next_id": get("next_id"),
            "slot_end": get("slot_end")}


def _compact_and_grow(s: dict, need: np.ndarray, config: TrackerConfig, xp) -> dict:
    """Make room for ``need (B,)`` births per environment: compact (creation order kept), then
    grow the slots (``on_full = "grow"``) or raise."""
    slots = s["fl"].shape[1]
    alive_np = xp.numpy(s["alive"])
    perm = np.argsort(~alive_np, axis=1, kind="stable")  # live slots first, in slot order
    s = dict(s)
    for key in ("fl", "it", "alive"):
        s[key] = xp.gather_slots(s[key], perm)
    s["extra"] = {k: xp.gather_slots(v, perm) for k, v in s["extra"].items()}
    n_alive = alive_np.sum(1)
    s["slot_end"] = xp.asarray(n_alive.astype(np.int64))
    required = int((n_alive + need).max())
    if required > slots:
        if config.on_full == "raise":
            raise RuntimeError(
                f"track capacity {slots} exceeded: an environment needs {required} slots"
                " (TrackerConfig.on_full='raise')"
            )
        grown = max(2 * slots, required)
        batch = alive_np.shape[0]
        fl, it, empty = _empty_rows(config, batch, grown - slots, xp)
        s["fl"] = _cat_slots(xp, s["fl"], fl)
        s["it"] = _cat_slots(xp, s["it"], it)
        s["alive"] = _cat_slots(xp, s["alive"], empty)
        s["extra"] = {
            k: _cat_slots(xp, v, xp.zeros((batch, grown - slots) + tuple(v.shape[2:]), v.dtype))
            for k, v in s["extra"].items()
        }
    return s


def _cat_slots(xp, a, b):
    return torch.cat([a, b], 1) if xp.is_torch else np.concatenate([a, b], 1)


# ----------------------------------------------------------------------------- compiled NumPy path
#
# Without gradients, predict, update and birth run as compiled loops over the slots. Each does
# the IEEE operations of kalman.predict_cv / update_cv, geometry.wrap_angle /
# orientation_correction and _confidence in the same order and in the filter's dtype (every
# constant comes in that dtype: a Python float would promote float32 to float64), so both paths
# give bitwise-identical states (tests/test_tracker.py). They write in place into arrays the
# step has made itself, never into the caller's state.

_jit = numba.njit(cache=True, nogil=True)
_SCORE_MODE_CODE = {mode: i for i, mode in enumerate(SCORE_MODES)}  # last 0, mean 1, max 2
# fl columns of the packed covariance: diagonal, its velocity part, P[i, i+7], P[i+7, i]
_P = _PC.start
_V, _U = _P + kalman.DIM_Z, _P + kalman.DIM_X
_L = _U + kalman.N_VEL


@_jit
def _wrap_scalar(a, pi, two_pi):
    """:func:`trackenv.geometry.wrap_angle` of one value."""
    if a >= pi:
        return a - two_pi
    if a < -pi:
        return a + two_pi
    return a


@_jit
def _predict_kernel(fl, q, angles):
    """``fl (B, K, 27)`` -> a new array: ``x = F x`` (yaw wrapped), ``P = F P F^T + Q`` on the
    compact covariance (:func:`trackenv.kalman.predict_cv`), scores kept."""
    pi, two_pi = angles[0], angles[1]
    out = np.empty_like(fl)
    for b in range(fl.shape[0]):
        for k in range(fl.shape[1]):
            f, o = fl[b, k], out[b, k]
            for i in range(kalman.DIM_X):
                o[i] = f[i]
            for i in range(kalman.N_VEL):
                o[i] = f[i] + f[kalman.DIM_Z + i]  # x = F x
                uv = f[_U + i] + f[_V + i]
                o[_P + i] = ((f[_P + i] + f[_L + i]) + uv) + q[i]
                o[_U + i] = uv
                o[_L + i] = f[_L + i] + f[_V + i]
            o[_YAW] = _wrap_scalar(o[_YAW], pi, two_pi)
            for i in range(kalman.N_VEL, kalman.DIM_X):
                o[_P + i] = f[_P + i] + q[i]
            o[_SCORE] = f[_SCORE]
    return out


@_jit
def _update_kernel(fl, it, trk_to_det, z_c, score_c, r_c, joseph, score_mode, cav_bit, angles):
    """In place: each slot ``(b, k)`` with ``d = trk_to_det[b, k] >= 0`` takes the update with
    detection ``z_c[b, d]`` (``R = diag(r_c[b, d])``): orientation correction, Kalman update on
    the compact covariance (:func:`trackenv.kalman.update_cv`), yaw wrap, confidence, counters
    (``hits += 1``, ``since_update = 0``, ``cavs |= cav_bit``)."""
    pi, two_pi, half_pi = angles[0], angles[1], angles[2]
    three_half_pi, one = angles[3], angles[4]
    nz, nv = kalman.DIM_Z, kalman.N_VEL
    x, y = np.empty(kalman.DIM_X, fl.dtype), np.empty(nz, fl.dtype)
    k_, a, s_inv = np.empty(nz, fl.dtype), np.empty(nz, fl.dtype), np.empty(nz, fl.dtype)
    kv, hits_f = np.empty(nv, fl.dtype), np.empty(1, fl.dtype)
    for b in range(trk_to_det.shape[0]):
        for k in range(trk_to_det.shape[1]):
            d = trk_to_det[b, k]
            if d < 0:
                continue
            f, z, r = fl[b, k], z_c[b, d], r_c[b, d]
            # orientation correction (geometry.orientation_correction)
            pre, obs = _wrap_scalar(f[_YAW], pi, two_pi), _wrap_scalar(z[_YAW], pi, two_pi)
            gap = abs(obs - pre)
            turned = pre + pi
            if turned >= pi:
                turned = turned - two_pi
            if gap > half_pi and gap < three_half_pi:
                pre = turned
            if abs(obs - pre) >= three_half_pi:
                pre = pre + two_pi if obs > 0 else pre - two_pi
            for i in range(kalman.DIM_X):
                x[i] = f[i]
            x[_YAW] = pre
            for j in range(nz):
                s_inv[j] = one / (f[_P + j] + r[j])  # S^-1 = 1 / (P_jj + R_jj)
                k_[j] = f[_P + j] * s_inv[j]  # K[j, j]
                y[j] = (obs if j == _YAW else z[j]) - x[j]  # z - H x
                a[j] = one - k_[j]  # (I - K H)[j, j]
            for i in range(nv):
                kv[i] = f[_L + i] * s_inv[i]  # K[i+7, i]
            for j in range(nz):
                x[j] = x[j] + k_[j] * y[j]
            for i in range(nv):
                x[nz + i] = x[nz + i] + kv[i] * y[i]
            for i in range(nv):  # the velocity blocks read the old P: before the diagonal
                p3, u, lo, v, bi = f[_P + i], f[_U + i], f[_L + i], f[_V + i], -kv[i]
                if joseph:
                    ap, kr, kvr = a[i] * p3, k_[i] * r[i], kv[i] * r[i]
                    lo_ap = bi * p3 + lo  # (A P)[i+7, i]
                    f[_U + i] = (ap * bi + a[i] * u) + kr * kv[i]
                    f[_L + i] = lo_ap * a[i] + kvr * k_[i]
                    f[_V + i] = (lo_ap * bi + (bi * u + v)) + kvr * kv[i]
                else:
                    f[_U + i] = a[i] * u
                    f[_L + i] = bi * p3 + lo
                    f[_V + i] = bi * u + v
            for j in range(nz):
                pz = f[_P + j]
                if joseph:
                    f[_P + j] = (a[j] * pz) * a[j] + (k_[j] * r[j]) * k_[j]
                else:
                    f[_P + j] = a[j] * pz
            for i in range(kalman.DIM_X):
                f[i] = x[i]
            f[_YAW] = _wrap_scalar(x[_YAW], pi, two_pi)
            old, det_score = f[_SCORE], score_c[b, d]
            if score_mode == 2:  # max
                f[_SCORE] = det_score if det_score > old else old
            elif score_mode == 1:  # running mean over the matched detections
                hits_f[0] = it[b, k, _HITS] + 1
                f[_SCORE] = old + (det_score - old) / hits_f[0]
            else:
                f[_SCORE] = det_score
            it[b, k, _HITS] += 1
            it[b, k, _SINCE] = 0
            it[b, k, _CAVS] |= cav_bit


@_jit
def _birth_kernel(fl, it, alive, env, det, slot, new_id, z_c, score_c, p0_c, first_id, cav_bit):
    """In place: slot ``slot[m]`` of environment ``env[m]`` becomes a new track from detection
    ``det[m]``: ``x0 = (z, 0, 0, 0)``, ``P0 = diag(p0_c[env, det])``, one hit."""
    for m in range(env.shape[0]):
        b, d, k = env[m], det[m], slot[m]
        f = fl[b, k]
        f[:] = 0
        for j in range(kalman.DIM_Z):
            f[j] = z_c[b, d, j]
        for j in range(kalman.DIM_X):
            f[_P + j] = p0_c[b, d, j]
        f[_SCORE] = score_c[b, d]
        it[b, k, _ID] = new_id[m]
        it[b, k, _ORDER] = new_id[m] - first_id
        it[b, k, _HITS] = 1
        it[b, k, _AGE] = 0
        it[b, k, _SINCE] = 0
        it[b, k, _CAVS] = cav_bit
        alive[b, k] = True


# ----------------------------------------------------------------------------- step


def _with_yaw(xp, v, yaw):
    """``v (..., n)`` with column 3 replaced by ``yaw (...)`` (out of place)."""
    return xp.cat([v[..., :_YAW], yaw[..., None], v[..., _YAW + 1:]])


def _cav_update(s, c, matching, boxes, score, r_det, consts, extra, config, xp):
    """Update the tracks matched to CAV ``c``'s detections: the matched rows are gathered,
    updated and written back out of place (``index_put``); on the NumPy path one compiled loop
    updates them in place."""
    env, slot = np.nonzero(matching.trk_to_det >= 0)
    if not len(env):
        return s
    if not xp.is_torch:
        r_c = _cav_diagonal(consts.r, r_det, c, matching.det_to_trk.shape)
        _update_kernel(s["fl"], s["it"], matching.trk_to_det, boxes[:, c], score[:, c], r_c,
                       config.joseph, _SCORE_MODE_CODE[config.score_mode], 1 << c, consts.angles)
        return _put_extra(s, (env, slot), c, matching.trk_to_det[env, slot], extra, xp)
    det = matching.trk_to_det[env, slot]
    env_x, slot_x, det_x = xp.asarray(env), xp.asarray(slot), xp.asarray(det)
    rows = s["fl"][env_x, slot_x]  # (M, 27)
    z = boxes[env_x, c, det_x]  # (M, 7)
    r = consts.r if r_det is None else r_det[env_x, c, det_x]
    pre, obs = geometry.orientation_correction(rows[:, _YAW], z[:, _YAW])
    x, pc = kalman.update_cv(_with_yaw(xp, rows[:, _X], pre), rows[:, _PC],
                             _with_yaw(xp, z, obs), r, joseph=config.joseph)
    x = _with_yaw(xp, x, geometry.wrap_angle(x[:, _YAW]))
    it_rows = s["it"][env_x, slot_x]
    conf = _confidence(rows[:, _SCORE], score[env_x, c, det_x], it_rows[:, _HITS], config, xp)
    s = dict(s)
    s["fl"] = xp.index_put(s["fl"], (env, slot), xp.cat([x, pc, conf[:, None]]))
    cav_bit = np.zeros(len(_INT_KEYS), dtype=np.int64)
    cav_bit[_CAVS] = 1 << c
    # hits += 1, since_update = 0, cavs |= 2^c
    s["it"] = xp.index_put(s["it"], (env, slot),
                           (it_rows * consts.hit_mul + consts.hit_add) | xp.asarray(cav_bit))
    return _put_extra(s, (env, slot), c, det, extra, xp)


def _cav_diagonal(const: np.ndarray, per_det, c: int, shape) -> np.ndarray:
    """CAV ``c``'s covariance diagonals per detection ``(B, D, n)``: ``per_det[:, c]`` of the
    per-detection values ``(B, C, D, n)``, or the config's ``const (n,)`` broadcast to ``shape
    = (B, D)`` when there are none."""
    if per_det is None:
        return np.broadcast_to(const, tuple(shape) + const.shape)
    return per_det[:, c]


def _put_extra(s, index, c, det, extra, xp):
    """Slots ``index = (env, slot)`` take the ``extra`` values of CAV ``c``'s detections ``det``
    (out of place)."""
    if not extra:
        return s
    env_x, det_x = xp.asarray(index[0]), xp.asarray(det)
    s = dict(s)
    s["extra"] = {k: xp.index_put(v, index, extra[k][env_x, c, det_x])
                  for k, v in s["extra"].items()}
    return s


def _confidence(old, det_score, hits, config: TrackerConfig, xp):
    """A matched track's new confidence ``(M,)`` from its old one, the detection's score and
    its hits before this update (``score_mode``)."""
    if config.score_mode == "max":
        return xp.where(det_score > old, det_score, old)
    if config.score_mode == "mean":
        n = xp.asarray(xp.numpy(hits) + 1, old.dtype)
        return old + (det_score - old) / n  # running mean over the n matched detections
    return det_score


def _far_from_tracks(s, env, det_xz, gap: float, xp) -> np.ndarray:
    """``(M,)`` whether each candidate's ground-plane centre ``det_xz (M, 2)`` is at least
    ``gap`` from every live track of its environment ``env (M,)``."""
    fl, alive = xp.numpy(s["fl"]), xp.numpy(s["alive"])
    d2 = ((fl[env][..., [0, 2]] - det_xz[:, None]) ** 2).sum(-1)  # (M, K)
    return ~(alive[env] & (d2 < gap * gap)).any(1)


def _rank_within(counts: np.ndarray) -> np.ndarray:
    """``0 .. n - 1`` for each ``n`` of ``counts``, concatenated."""
    return np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)


def _write_births(s, c, env, det, slot, new_id, boxes, score, p0_det, consts, config, xp):
    """The torch path's births: new rows ``x0 = (z, 0)``, ``P0 = diag(p0)``, one hit, written
    out of place."""
    env_x, det_x = xp.asarray(env), xp.asarray(det)
    fl = s["fl"]
    m = len(env)
    p0 = xp.broadcast_rows(consts.p0, m) if p0_det is None else p0_det[env_x, c, det_x]
    row = xp.cat([
        boxes[env_x, c, det_x], xp.zeros((m, kalman.DIM_X - kalman.DIM_Z), fl.dtype),  # x0
        p0, xp.zeros((m, kalman.N_PACKED - kalman.DIM_X), fl.dtype),  # P0 = diag(p0)
        score[env_x, c, det_x][:, None],
    ])
    it_row = np.zeros((m, len(_INT_KEYS)), dtype=np.int64)
    it_row[:, _ID] = new_id
    it_row[:, _ORDER] = new_id - config.first_id
    it_row[:, _HITS] = 1
    it_row[:, _CAVS] = 1 << c
    s["fl"] = xp.index_put(fl, (env, slot), row)
    s["it"] = xp.index_put(s["it"], (env, slot), xp.asarray(it_row))
    s["alive"] = xp.index_put(s["alive"], (env, slot), True)
    return s


def _cav_births(s, c, matching, boxes, score, p0_det, consts, extra, config, xp, det_track):
    """One new track per unmatched detection of CAV ``c`` whose score reaches
    ``birth_score`` and that is ``birth_gap`` away from every live track, appended in birth
    order."""
    n_new = matching.num_births
    if not n_new.any():
        return s
    env = np.repeat(np.arange(len(n_new)), n_new)
    det = matching.births[env, _rank_within(n_new)]
    if config.birth_score > 0 or config.birth_gap > 0:
        keep = xp.numpy(score)[env, c, det] >= config.birth_score
        if config.birth_gap > 0:
            det_xz = xp.numpy(boxes)[env, c, det][:, [0, 2]]
            keep &= _far_from_tracks(s, env, det_xz, config.birth_gap, xp)
        env, det = env[keep], det[keep]
        n_new = np.bincount(env, minlength=len(n_new))
        if not n_new.any():
            return s
    rank = _rank_within(n_new)
    slot = xp.numpy(s["slot_end"])[env] + rank
    det_track[env, c, det] = slot
    new_id = xp.numpy(s["next_id"])[env] + rank
    s = dict(s)
    if xp.is_torch:
        s = _write_births(s, c, env, det, slot, new_id, boxes, score, p0_det, consts, config, xp)
    else:
        p0_c = _cav_diagonal(consts.p0, p0_det, c, matching.det_to_trk.shape)
        _birth_kernel(s["fl"], s["it"], s["alive"], env, det, slot, new_id, boxes[:, c],
                      score[:, c], p0_c, config.first_id, 1 << c)
    s = _put_extra(s, (env, slot), c, det, extra, xp)
    added = xp.asarray(n_new.astype(np.int64))
    s["next_id"] = s["next_id"] + added
    s["slot_end"] = s["slot_end"] + added
    return s


def _ensure_extra(s: dict, extra, batch: int, xp) -> dict:
    if not extra:
        return s
    missing = [k for k in extra if k not in s["extra"]]
    if not missing:
        return s
    slots = s["fl"].shape[1]
    s = dict(s)
    s["extra"] = dict(s["extra"])
    for k in missing:
        v = extra[k]
        s["extra"][k] = xp.zeros((batch, slots) + tuple(v.shape[3:]), v.dtype)
    return s


def _step_arrays(s: dict, boxes, score, mask_np: np.ndarray, config: TrackerConfig, xp, *,
                 residuals=None, extra=None):
    """The frame step on a dict of backend arrays (see :func:`step`); returns ``(s, out)``."""
    batch, n_cav, n_det = mask_np.shape
    consts = _constants(config, xp)
    s = _ensure_extra(s, extra, batch, xp)
    need = mask_np.sum((1, 2))
    if (xp.numpy(s["slot_end"]) + need > s["fl"].shape[1]).any():
        s = _compact_and_grow(s, need, config, xp)
    if residuals is None:
        p0_det = r_det = None
    else:
        bad = ~np.isfinite(xp.numpy(residuals)) & mask_np[..., None]
        if bad.any():
            b, c, d, k = np.argwhere(bad)[0]
            raise ValueError(
                f"covariance residuals must be finite: environment {b}, CAV {c}, detection {d},"
                f" component {k} is {xp.numpy(residuals)[b, c, d, k]}"
            )
        p0_det = kalman.diagonal_from_residuals(residuals, config.p0_diag,
                                                min_variance=config.min_variance)
        r_det = kalman.diagonal_from_residuals(residuals[..., :kalman.DIM_Z], config.r_diag,
                                               min_variance=config.min_variance)

    # frame_count += 1; predict every track (since_update += 1, age += 1)
    s = dict(s)
    s["frame_count"] = s["frame_count"] + 1
    fl = s["fl"]
    if xp.is_torch:
        x, pc = kalman.predict_cv(fl[..., _X], fl[..., _PC], consts.q)
        x = _with_yaw(xp, x, geometry.wrap_angle(x[..., _YAW]))
        s["fl"] = xp.cat([x, pc, fl[..., _SCORE:]])
    else:  # new arrays: the compiled updates and births below write into them
        s["fl"] = _predict_kernel(fl, consts.q, consts.angles)
        s["alive"] = s["alive"].copy()
    s["it"] = s["it"] + consts.predict_add * s["alive"][..., None]

    det_track = np.full((batch, n_cav, n_det), -1, dtype=np.int64)
    det_born = np.zeros((batch, n_cav, n_det), dtype=bool)
    affinity_dtype = np.float32 if config.affinity_dtype == "float32" else np.float64
    for c in range(n_cav):
        if not mask_np[:, c].any():
            continue
        fl_np = xp.numpy(s["fl"])
        trk_var = det_var = None
        if config.metric == "mahalanobis":
            trk_var = fl_np[..., kalman.DIM_X:kalman.DIM_X + kalman.DIM_Z]
            det_var = _cav_diagonal(xp.numpy(consts.r),
                                    None if r_det is None else xp.numpy(r_det), c, (batch, n_det))
        matching = association.associate(
            xp.numpy(boxes[:, c]), mask_np[:, c], fl_np[..., :kalman.DIM_Z],
            xp.numpy(s["alive"]), metric=config.metric, threshold=config.threshold,
            algorithm=config.algorithm, det_var=det_var, trk_var=trk_var,
            affinity_dtype=affinity_dtype,
        )
        det_track[:, c] = matching.det_to_trk
        s = _cav_update(s, c, matching, boxes, score, r_det, consts, extra, config, xp)
        s = _cav_births(s, c, matching, boxes, score, p0_det, consts, extra, config, xp,
                        det_track)
        det_born[:, c] = (det_track[:, c] >= 0) & (matching.det_to_trk < 0)

    # output rule, then deaths
    it, alive, fl = s["it"], s["alive"], s["fl"]
    young = (s["frame_count"] <= config.min_hits)[:, None]
    recent = it[..., _SINCE] < config.max_age
    emit = alive & recent & ((it[..., _HITS] >= config.min_hits) | young)
    if not config.emit_coasting:
        emit = emit & (it[..., _SINCE] == 0)
    out_score = _existence_score(s, config, xp) if config.existence else fl[..., _SCORE]
    if config.single_cav_factor != 1.0:
        supported = _seen_by_two_cavs(it[..., _CAVS])
        out_score = xp.where(supported, out_score, out_score * config.single_cav_factor)
    out = {
        "emit": emit, "box": fl[..., :kalman.DIM_Z], "track_id": it[..., _ID],
        "score": out_score, "order": it[..., _ORDER], "alive": alive,
        "det_track": det_track, "det_born": det_born, "extra": dict(s["extra"]),
    }
    s["alive"] = alive & recent
    return s, out


def _seen_by_two_cavs(cavs):
    """``cavs (B, K)`` CAV bit sets -> whether at least two bits are set (two CAVs matched)."""
    return (cavs & (cavs - 1)) != 0


def existence_features(fl: np.ndarray, it: np.ndarray, alive: np.ndarray) -> np.ndarray:
    """Per-slot features ``(B, K, F)`` of :data:`EXISTENCE_FEATURES` (numpy, no gradients)
    from the packed state (floats ``fl (B, K, 27)``, counters ``it (B, K, 6)``, ``alive``):
    confidence, ``log(1 + hits)``, ``log(1 + age)``, ``hits / (age + 1)``, coasting (not
    updated this frame), matched by two CAVs, matched by the receiver, range / 100 m, closeness
    to an older live track ``max exp(-d^2 / 2)`` (``d`` the ground-plane centre distance in m:
    duplicates), the box's bottom ``y``, ``l``, ``w``, ``h`` and the ground-plane speed (m per
    frame)."""
    hits, age, cavs = it[..., _HITS], it[..., _AGE], it[..., _CAVS]
    xz = fl[..., [0, 2]].astype(np.float64)
    d2 = ((xz[:, :, None] - xz[:, None]) ** 2).sum(-1)  # (B, K, K)
    order = it[..., _ORDER]
    older = alive[:, None, :] & (order[:, None, :] < order[:, :, None])
    near = np.zeros(d2.shape)
    near[older] = np.exp(-d2[older] / (2.0 * _NEAR_SCALE ** 2))  # only pairs with a live track
    near = near.max(-1)
    phi = [
        fl[..., _SCORE], np.log1p(hits), np.log1p(age), hits / (age + 1.0),
        it[..., _SINCE] > 0, _seen_by_two_cavs(cavs), (cavs & 1) != 0,
        np.hypot(xz[..., 0], xz[..., 1]) / _RANGE_SCALE, near,
        fl[..., 1], fl[..., 4], fl[..., 5], fl[..., 6], np.hypot(fl[..., 7], fl[..., 9]),
    ]
    return np.stack([np.asarray(f, dtype=np.float64) for f in phi], -1)


def _existence_layers(hidden: tuple[int, ...]) -> list[tuple[int, int]]:
    widths = (len(EXISTENCE_FEATURES), *hidden, 1)
    return list(zip(widths[:-1], widths[1:], strict=True))


def existence_param_count(hidden: tuple[int, ...] = ()) -> int:
    """Parameters of an existence model with hidden widths ``hidden``: the feature mean and
    standard deviation ``(F,)`` each, then per layer ``W (in, out)`` row-major and ``b (out,)``."""
    return 2 * len(EXISTENCE_FEATURES) + sum(i * o + o for i, o in _existence_layers(hidden))


def existence_probability(phi: np.ndarray, params, hidden: tuple[int, ...] = ()) -> np.ndarray:
    """``(...)`` probabilities from features ``phi (..., F)``: standardise ``u = (phi - mu) /
    sd``, then ``u <- tanh(u W + b)`` per hidden layer and ``sigmoid(u W + b)`` at the end."""
    params = np.asarray(params, dtype=np.float64)
    n = len(EXISTENCE_FEATURES)
    u = (phi - params[:n]) / params[n:2 * n]
    at = 2 * n
    for k, (i, o) in enumerate(_existence_layers(hidden)):
        w, b = params[at:at + i * o].reshape(i, o), params[at + i * o:at + i * o + o]
        at += i * o + o
        u = u @ w + b
        if k < len(hidden):
            u = np.tanh(u)
    return 1.0 / (1.0 + np.exp(-u[..., 0]))


def _existence_score(s: dict, config: TrackerConfig, xp):
    """Existence probability ``(B, K)`` of the state's live tracks (``config.existence``; 0 in
    free slots)."""
    fl, alive = xp.numpy(s["fl"]), xp.numpy(s["alive"])
    phi = existence_features(fl, xp.numpy(s["it"]), alive)
    p = np.zeros(alive.shape)
    p[alive] = existence_probability(phi[alive], config.existence, config.existence_hidden)
    return xp.asarray(p.astype(fl.dtype))


def _out_tensordict(out: dict, batch: int) -> TensorDict:
    from tensordict import TensorDict  # see _to_state

    source = {k: _tensor(v) for k, v in out.items() if k != "extra"}
    if out["extra"]:
        slots = out["emit"].shape[1]
        source["extra"] = TensorDict({k: _tensor(v) for k, v in out["extra"].items()},
                                     batch_size=[batch, slots])
    return TensorDict(source, batch_size=[batch])


def _needs_torch(state: TensorDict, *tensors) -> bool:
    """Gradients are wanted when grad mode is on and an input requires grad."""
    if not torch.is_grad_enabled():
        return False
    candidates = [state["x"], state["P"], state["score"], *tensors]
    if "extra" in state.keys():
        candidates += list(state["extra"].values())
    return any(isinstance(t, torch.Tensor) and t.requires_grad for t in candidates)


def step(state: TensorDict, boxes, score, mask, config: TrackerConfig, *, residuals=None,
         extra=None):
    """Process one frame; returns ``(new_state, out)``.

    ``boxes (B, C, D, 7)`` internal order ``(x, y, z, ry, l, w, h)``, ``score (B, C, D)``,
    ``mask (B, C, D)`` bool (valid detections; padding may be anywhere), CAV 0 the receiver.
    ``residuals (B, C, D, 10)`` or None: DMSTrack's per-detection covariance residuals ``s``;
    a track born from a detection starts with ``P0 = diag(d)``, a detection updates with
    ``R = diag(d_R)`` (:func:`trackenv.kalman.diagonal_from_residuals`); None uses the config's
    ``p0_diag`` / ``r_diag``. ``extra``: mapping of per-detection tensors ``(B, C, D, ...)``
    carried into the state as the values of each track's last matched detection.

    ``out`` (batch ``[B]``): ``emit (B, K)`` the output rule (write emitted tracks in decreasing
    ``order``); ``box (B, K, 7)`` every slot's current box (posterior if updated this frame,
    prior if coasting; differentiable); ``track_id``, ``score`` (the confidence, times
    ``single_cav_factor`` for tracks matched by one CAV only), ``order (B, K)``;
    ``alive (B, K)`` the live tracks before this frame's deaths (what the training loss sees);
    ``det_track (B, C, D)`` the slot each detection updated or created (-1: padding, or a
    detection below ``birth_score`` that matched no track);
    ``det_born (B, C, D)`` whether it created a track; ``extra`` the carried values.

    Without gradients (grad mode off, or no input requiring grad) the step runs in numpy and
    returns tensors sharing its arrays; with gradients it runs the same code in torch.
    """
    extra = dict(extra) if extra else {}
    use_torch = _needs_torch(state, boxes, score, residuals, *extra.values())
    xp = _backend(use_torch)
    fdt = xp.float_dtype(config)
    if use_torch:
        boxes, score = boxes.to(fdt), score.to(fdt)
        residuals = None if residuals is None else residuals.to(fdt)
    else:
        boxes = boxes.detach().cpu().numpy().astype(fdt, copy=False)
        score = score.detach().cpu().numpy().astype(fdt, copy=False)
        if residuals is not None:
            residuals = residuals.detach().cpu().numpy().astype(fdt, copy=False)
        extra = {k: v.detach().cpu().numpy() for k, v in extra.items()}
    mask_np = mask.detach().cpu().numpy().astype(bool)
    batch = mask_np.shape[0]
    s, out = _step_arrays(_from_state(state, xp), boxes, score, mask_np, config, xp,
                          residuals=residuals, extra=extra)
    return _to_state(s, batch), _out_tensordict(out, batch)


# ----------------------------------------------------------------------------- training loss


def live_boxes(state_or_out: TensorDict):
    """``(box (B, K, 7), live (B, K))`` of a state (its live tracks) or a step output (the
    tracks alive before that frame's deaths)."""
    if "box" in state_or_out.keys():
        return state_or_out["box"], state_or_out["alive"]
    return state_or_out["x"][..., :kalman.DIM_Z], state_or_out["alive"]


def _pairs(state_or_out: TensorDict, gt_boxes, gt_mask, gate: float):
    """The pairs of :func:`tracking_loss`: ``(ground truth (P, 7), track box (P, 7), env (P,),
    track slot (P,))``."""
    if not (math.isfinite(gate) and gate > 0):
        raise ValueError(f"gate must be a positive distance ({gate})")
    box, live = live_boxes(state_or_out)
    gt_boxes = gt_boxes.to(box.dtype)
    with torch.no_grad():
        dist = geometry.pairwise(geometry.center_distance_bev, gt_boxes.detach(),
                                 box.detach()).numpy()
    live_np, gt_np = live.numpy(), gt_mask.detach().numpy().astype(bool)
    env, gi, ti = map(torch.from_numpy, association.greedy_assign(
        dist, gt_np[:, :, None] & live_np[:, None, :] & (dist < gate)))
    return gt_boxes[env, gi], box[env, ti], env, ti


def _errors(gt, trk):
    """``|| gt - track ||_2 (P,)`` of paired boxes, the ground truth's yaw orientation-corrected
    against the track's wrapped yaw."""
    obs = geometry.wrap_angle(trk[..., _YAW])
    pre, _ = geometry.orientation_correction(gt[..., _YAW], obs)
    diff = _with_yaw(_TorchBackend, gt, pre) - _with_yaw(_TorchBackend, trk, obs)
    return torch.linalg.vector_norm(diff, dim=-1)


def _sums(env, per_pair, batch: int):
    """``(sum (B,), pairs (B,) int64)`` of per-pair values over each environment."""
    total = per_pair.new_zeros(batch).index_add(0, env, per_pair)
    count = torch.zeros(batch, dtype=torch.int64).index_add(0, env, torch.ones_like(env))
    return total, count


def tracking_loss(state_or_out: TensorDict, gt_boxes, gt_mask, *, gate: float = 4.0):
    """DMSTrack's regression loss of one frame; returns ``(sum (B,), pairs (B,) int64)``.

    Ground-truth boxes ``gt_boxes (B, G, 7)`` (internal order, ``gt_mask (B, G)``) are matched
    greedily to the live tracks by BEV centre distance (without gradients); each pair closer
    than ``gate`` metres adds ``|| gt - track ||_2`` over the 7-vector, the ground truth's yaw
    orientation-corrected against the track's wrapped yaw (as DMSTrack does). The default gate
    is 4 m, the value of the released DMSTrack code that produced its published numbers and
    checkpoint (the paper's text says 2 m). Divide the sum over a sub-sequence by its pairs.
    """
    gt, trk, env, _ = _pairs(state_or_out, gt_boxes, gt_mask, gate)
    return _sums(env, _errors(gt, trk), state_or_out["alive"].shape[0])


TRACK_TERMS = ("error", "iou")


def track_terms(state_or_out: TensorDict, gt_boxes, gt_mask, *, gate: float = 4.0,
                measure: str = "error"):
    """:func:`tracking_loss` and each live track's term, from one pairing.

    Returns ``(sum (B,), pairs (B,), term (B, K), paired (B, K) bool)``: the loss's two values,
    and for each track paired with ground truth its ``|| gt - track ||_2`` (``measure
    "error"``; ``term.sum(1)`` is the sum) or its 3D IoU with that ground truth (``"iou"``, no
    gradient); 0 where not ``paired`` (no ground truth within ``gate``, or not live).
    """
    if measure not in TRACK_TERMS:
        raise ValueError(f"measure must be one of {TRACK_TERMS}, got {measure!r}")
    gt, trk, env, ti = _pairs(state_or_out, gt_boxes, gt_mask, gate)
    error = _errors(gt, trk)
    total, count = _sums(env, error, state_or_out["alive"].shape[0])
    if measure == "iou":
        with torch.no_grad():
            term = torch.from_numpy(geometry.iou_3d(gt.detach().numpy(), trk.detach().numpy()))
        term = term.to(trk.dtype)
    else:
        term = error
    shape = state_or_out["alive"].shape
    per_track = term.new_zeros(shape).index_put((env, ti), term)
    paired = torch.zeros(shape, dtype=torch.bool).index_put(
        (env, ti), torch.ones_like(env, dtype=torch.bool))
    return total, count, per_track, paired
