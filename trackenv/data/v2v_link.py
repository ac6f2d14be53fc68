"""The V2V link: message latency and packet loss between each CAV and the receiver, seeded.

Every frame each CAV other than the receiver (CAV 0, which has no link) sends one message: its
detections of that frame. A message is lost (Bernoulli per message, or the bursty
Gilbert-Elliott channel: a good state that delivers and a bad state that loses, with mean burst
length ``burst_length`` messages and stationary loss rate ``packet_loss``, which this channel
reaches only up to ``burst_length / (burst_length + 1)``: a higher rate is refused, as it needs
longer bursts) or delivered after
``latency_ms`` plus, per message, an exponential extra delay of mean ``jitter_ms``. At the data's
``frame_rate_hz`` (10 Hz for V2V4Real) a message captured at frame ``t`` with delay ``d`` ms
arrives for frame ``t + ceil(d / period)``; messages arriving after a sequence's last frame are
not delivered. :func:`deliver` turns a CAV's detection table into the table the receiver gets,
each row with the frame it arrives at and its **age** (frames since capture), which the tracker
fuses (:func:`trackenv.tracker.step_bank` ``age=``) and the envs observe.

Where the receiver's poses are known and the tracker compensates ego motion (synthetic data,
``--poses``) a delayed box is moved into the receiver's frame at its arrival, and the tracker's
velocities are the objects' own. On V2V4Real (no poses) it stays in the receiver's frame at its
capture and the tracks' velocities are relative to the receiver: the tracker's forward
prediction with the matched track's velocity then compensates the receiver's translation over
the delay too (to first order), but not its rotation.

Draws depend only on ``(seed, sequence name, CAV index)``: a run is reproducible, and a
sequence's link does not depend on which other sequences are tracked with it.
"""

from __future__ import annotations

import math
import zlib
from dataclasses import dataclass, fields

import numpy as np

from trackenv import geometry
from trackenv.data.v2v4real import DetectionTable
from trackenv.geometry import ego_motion

__all__ = ["LOSS_MODELS", "LinkConfig", "deliver", "deliver_sequences", "link_rng",
           "links_from_config", "message_delays", "message_lost"]

LOSS_MODELS = ("bernoulli", "gilbert_elliott")
_MAX_LATENCY_MS = 60_000.0  # a minute: beyond it every message of a sequence is stale
_MAX_FRAME_RATE_HZ = 1000.0  # delays in frames stay far inside int64 (a minute: 6e4 frames)
_REACH_TOL = 1e-12  # rounding slack of the Gilbert-Elliott bound p <= b / (b + 1)


def _check_reachable(p: float, b: float) -> None:
    """Refuse a Gilbert-Elliott loss rate ``p`` the channel cannot reach with mean burst length
    ``b``: a good state delivers at least one message, so the stationary loss
    ``g / (g + 1 / b)`` (``g = P(good -> bad) <= 1``) is at most ``b / (b + 1)``. ``p = 1``
    (every message lost, no good state) is allowed."""
    if 0 < p < 1 and p / (b * (1.0 - p)) > 1.0 + _REACH_TOL:  # g = p / (b (1 - p)) <= 1
        raise ValueError(
            f"LinkConfig.packet_loss {p:g} is out of reach of the Gilbert-Elliott channel with"
            f" burst_length {b:g}: its loss rate is at most b / (b + 1) = {b / (b + 1):.4g};"
            f" use burst_length >= p / (1 - p) = {p / (1 - p):.4g} for this loss, or"
            " loss_model 'bernoulli'")


@dataclass(frozen=True)
class LinkConfig:
    """One CAV's link to the receiver; the defaults are a perfect link."""

    latency_ms: float = 0.0
    """fixed delay of every message (ms)"""
    jitter_ms: float = 0.0
    """mean of an exponential extra delay drawn per message (ms); 0: fixed latency"""
    packet_loss: float = 0.0
    """probability that a message is lost (the stationary rate for Gilbert-Elliott)"""
    loss_model: str = "bernoulli"
    """``"bernoulli"`` (independent losses) or ``"gilbert_elliott"`` (bursts)"""
    burst_length: float = 1.0
    """Gilbert-Elliott: mean number of consecutive messages lost in a burst (>= 1)"""
    frame_rate_hz: float = 10.0
    """frames per second of the data (V2V4Real: 10 Hz)"""

    def __post_init__(self):
        for name in ("latency_ms", "jitter_ms", "packet_loss", "burst_length", "frame_rate_hz"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise ValueError(f"LinkConfig.{name} must be a number ({value!r})")
        for name, high in (("latency_ms", _MAX_LATENCY_MS), ("jitter_ms", _MAX_LATENCY_MS)):
            value = getattr(self, name)
            if not (math.isfinite(value) and 0 <= value <= high):
                raise ValueError(f"LinkConfig.{name} must lie in [0, {high:g}] ms ({value!r})")
        if not 0 <= self.packet_loss <= 1:
            raise ValueError(f"LinkConfig.packet_loss must lie in [0, 1] ({self.packet_loss!r})")
        if self.loss_model not in LOSS_MODELS:
            raise ValueError(f"LinkConfig.loss_model must be one of {LOSS_MODELS}"
                             f" ({self.loss_model!r})")
        if not (math.isfinite(self.burst_length) and self.burst_length >= 1):
            raise ValueError(f"LinkConfig.burst_length must be >= 1 ({self.burst_length!r})")
        if not (math.isfinite(self.frame_rate_hz) and 0 < self.frame_rate_hz <= _MAX_FRAME_RATE_HZ):
            raise ValueError(f"LinkConfig.frame_rate_hz must lie in (0, {_MAX_FRAME_RATE_HZ:g}]"
                             f" ({self.frame_rate_hz!r})")
        if self.loss_model == "gilbert_elliott":
            _check_reachable(self.packet_loss, self.burst_length)

    @classmethod
    def from_dict(cls, values: dict) -> LinkConfig:
        """From a mapping (a run config's ``link`` entry); unknown keys are an error."""
        unknown = sorted(map(str, set(values) - {f.name for f in fields(cls)}))
        if unknown:
            raise ValueError(f"unknown LinkConfig fields {unknown}")
        return cls(**values)

    @property
    def perfect(self) -> bool:
        """No delay and no loss: the link delivers every message in its own frame."""
        return self.latency_ms == 0 and self.jitter_ms == 0 and self.packet_loss == 0


def links_from_config(value, num_cavs: int | None = None) -> tuple[LinkConfig, ...] | None:
    """A run config's ``link`` entry (None: perfect links; one mapping of :class:`LinkConfig`
    fields for every CAV after the receiver; or a list of one mapping per CAV) as one link per
    CAV after the receiver of ``num_cavs`` (None: only validated); errors name ``link`` or
    ``link[i]`` and the value."""
    if value is None:
        return None
    per_cav = value if isinstance(value, list) else [value]
    links = []
    for i, fields_i in enumerate(per_cav):
        where = f"link[{i}]" if isinstance(value, list) else "link"
        if not isinstance(fields_i, dict):
            raise ValueError(f"{where} must be a mapping of LinkConfig fields, or a list of one"
                             f" per CAV ({fields_i!r})")
        try:
            links.append(LinkConfig.from_dict(fields_i))
        except ValueError as exc:
            raise ValueError(f"{where}: {exc}") from None
    if num_cavs is None:
        return tuple(links)
    if not isinstance(value, list):
        links = links * (num_cavs - 1)
    if len(links) != num_cavs - 1:
        raise ValueError(f"link: {len(links)} entries for {num_cavs - 1} CAVs after the"
                         " receiver")
    return tuple(links)


def link_rng(seed: int, sequence: str, cav: int) -> np.random.Generator:
    """The generator of one sequence's link from one CAV (independent of the other sequences)."""
    return np.random.default_rng([int(seed), zlib.crc32(sequence.encode()), int(cav)])


def message_lost(link: LinkConfig, n: int, rng: np.random.Generator) -> np.ndarray:
    """``(n,)`` bool: which of ``n`` consecutive messages are lost.

    Gilbert-Elliott: the bad state (every message lost) is left with probability ``1 /
    burst_length`` per message and entered with ``g = p / (burst_length (1 - p))``, so that the
    stationary loss rate is ``p``; the first message starts in the stationary distribution.
    :class:`LinkConfig` refuses a ``p`` above ``b / (b + 1)``, where ``g`` would exceed 1."""
    p = float(link.packet_loss)
    if link.loss_model == "bernoulli" or p in (0.0, 1.0):
        return rng.random(n) < p
    leave = 1.0 / link.burst_length  # P(bad -> good)
    enter = min(1.0, p * leave / (1.0 - p))  # P(good -> bad)
    u = rng.random(n)
    lost = np.empty(n, dtype=bool)
    bad = u[0] < p if n else False
    for i in range(n):
        if i:
            bad = (u[i] >= leave) if bad else (u[i] < enter)
        lost[i] = bad
    return lost


def message_delays(link: LinkConfig, n: int, rng: np.random.Generator) -> np.ndarray:
    """``(n,)`` int64: frames between capture and arrival of each of ``n`` messages,
    ``ceil(d / period)`` for ``d = latency_ms + Exp(jitter_ms)`` (ms)."""
    delay_ms = np.full(n, float(link.latency_ms))
    if link.jitter_ms > 0:
        delay_ms = delay_ms + rng.exponential(link.jitter_ms, n)
    period_ms = 1000.0 / link.frame_rate_hz
    return np.ceil(delay_ms / period_ms - 1e-9).astype(np.int64)


def _to_arrival_frame(box3d: np.ndarray, capture: np.ndarray, arrive: np.ndarray,
                      motion: np.ndarray) -> np.ndarray:
    """File-order boxes ``(M, 7)`` seen in the receiver's frame at ``capture (M,)`` moved into
    its frame at ``arrive (M,)`` by the receiver's per-frame motions ``motion (T, 5)``
    (:func:`trackenv.geometry.ego_motion.relative_motion`: row ``t`` maps frame ``t - 1`` into
    ``t``), applied frame by frame as the tracker applies them to its tracks."""
    state = np.zeros((len(box3d), 1, 10))
    state[:, 0, :7] = geometry.file_to_internal(box3d)
    for lag in range(1, int((arrive - capture).max(initial=0)) + 1):
        rows = capture + lag <= arrive
        state[rows] = ego_motion.move_states(state[rows], np.ones((int(rows.sum()), 1), bool),
                                             motion[capture[rows] + lag])
    return geometry.internal_to_file(state[:, 0, :7])


def deliver(table: DetectionTable, first: int, num_frames: int, link: LinkConfig,
            rng: np.random.Generator, *, motion: np.ndarray | None = None
            ) -> tuple[DetectionTable, np.ndarray]:
    """What the receiver gets of one CAV's detections of one sequence (frames ``first ..
    first + num_frames - 1``): the delivered rows with ``frame`` the frame they arrive at,
    ordered by arrival, then capture, then file order, and their ages ``(M,)`` int64 (frames
    since capture). A perfect link returns the table itself and zero ages. With the receiver's
    motion ``(num_frames, 5)`` (the tracker's ego-motion compensation, which must then be on:
    its tracks' velocities are then the objects' own) a delayed box is moved from the
    receiver's frame at its capture into the one at its arrival; without it (V2V4Real) it stays
    where the receiver was when it was captured, as consistent with tracks whose velocities are
    relative to the receiver."""
    delivered, age, _ = _deliver(table, first, num_frames, link, rng, motion)
    return delivered, age


def _deliver(table: DetectionTable, first: int, num_frames: int, link: LinkConfig,
             rng: np.random.Generator, motion) -> tuple[DetectionTable, np.ndarray, np.ndarray]:
    """:func:`deliver` and the table rows ``(M,)`` it delivered, in its order."""
    if link.perfect:
        return table, np.zeros(len(table), dtype=np.int64), np.arange(len(table))
    t = table.frame - first
    lost = message_lost(link, num_frames, rng)  # draws in this order: losses, then delays
    delay = message_delays(link, num_frames, rng)
    arrive = t + delay[t]
    rows = np.flatnonzero(~lost[t] & (arrive < num_frames))
    rows = rows[np.lexsort((rows, t[rows], arrive[rows]))]
    out = table.select(rows)
    box3d = out.box3d
    if motion is not None and len(rows):
        box3d = _to_arrival_frame(box3d, t[rows], arrive[rows], np.asarray(motion))
    out = DetectionTable(frame=first + arrive[rows], type=out.type, box2d=out.box2d,
                         score=out.score, box3d=box3d, alpha=out.alpha)
    return out, (arrive - t)[rows].astype(np.int64), rows


def deliver_sequences(sequences, links, seed: int, *, motions=None, with_rows: bool = False):
    """``[(entry, [table_cav0, table_cav1, ...]), ...]`` as the receiver gets them over
    ``links`` (one :class:`LinkConfig` per CAV after the receiver; CAV 0 has no link); returns
    ``(sequences, ages)`` for :func:`trackenv.envs.track_data.pad_detections`, and with
    ``with_rows`` also, per sequence, each delivered row's index ``(M,)`` into its original CAV
    tables concatenated in CAV order. ``motions``: optional receiver motion ``(T, 5)`` per sequence
    (:func:`deliver`)."""
    out, ages, origin = [], [], []
    for i, (entry, tables) in enumerate(sequences):
        if len(links) != len(tables) - 1:
            raise ValueError(f"{len(tables) - 1} CAVs besides the receiver need as many links,"
                             f" got {len(links)}")
        got, age = [tables[0]], [np.zeros(len(tables[0]), dtype=np.int64)]
        rows, offset = [np.arange(len(tables[0]))], len(tables[0])
        for c, (table, link) in enumerate(zip(tables[1:], links, strict=True), start=1):
            delivered, a, r = _deliver(table, entry.first, entry.num_frames, link,
                                       link_rng(seed, entry.name, c),
                                       None if motions is None else motions[i])
            got.append(delivered)
            age.append(a)
            rows.append(offset + r)
            offset += len(table)
        out.append((entry, got))
        ages.append(age)
        origin.append(np.concatenate(rows))
    return (out, ages, origin) if with_rows else (out, ages)
