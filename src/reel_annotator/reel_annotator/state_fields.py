"""The plottable fields of a bag's topics and the decoding of a time window (Qt-free).

The state plots (:class:`reel_annotator.state_plot.StatePlotView`) offer every numeric field of
every topic by a readable name and plot the ticked ones over a window of bag time. This module
is their model; it imports neither Qt nor rclpy, and :class:`WindowDecoder` is what the plot's
worker thread (:mod:`reel_annotator.decode_worker`) runs.

Field names (:func:`fields_of`, from a topic's first message)
    * ``sensor_msgs/msg/JointState``: by the message's ``name`` array, ``'joint_2_l
      position'``, ``'joint_2_l velocity'``, ... (only the quantities the message fills; a
      later message with the joints in another order is read by name, a joint it lacks is
      NaN);
    * any other type: the dotted path of each numeric field, ``'pose.pose.position.x'``
      (nav_msgs/Odometry), ``'vector.x'`` (geometry_msgs/Vector3Stamped), numeric arrays
      indexed (``'data[0]'``, ``'pose.covariance[35]'``, at most :data:`MAX_ARRAY_FIELDS`
      elements) and sequences of messages too (``'markers[0].pose.position.x'``, at most
      :data:`MAX_SEQUENCE_FIELDS` elements); booleans plot as 0/1; strings and
      ``header.stamp`` (the x axis is the log time) are not offered. An element a later
      message lacks is NaN.

Window decoding (:meth:`WindowDecoder.decode`)
    The messages of each ticked topic with log time in ``[t0_ns, t1_ns]``, every ``step``-th
    one when there are more than ``max_samples`` (``step`` a power of two, so that windows
    that overlap share decoded samples). Samples are decoded in blocks of
    :data:`BLOCK_SAMPLES` and the blocks kept in an LRU cache (bounded in bytes), so a
    window that moves on decodes only what is new. The messages of a block are read with
    :meth:`~reel_annotator.bagmodel.EpisodeBag.raw` (the bag's lock is held only for each
    read); the ticked fields of those that share the first one's CDR layout are read at
    their byte offsets, all at once (:mod:`idrrl_interfaces.cdr_layout`: ~10 us a message
    here, most of it the read, against ~30-40 us for a deserialization), the others (joints
    in another order, other string lengths) are deserialized with the ROS2_JAZZY typestore
    outside the lock; a type that store lacks goes through
    :meth:`~reel_annotator.bagmodel.EpisodeBag.message` (the bag registers it from its
    schema). A message that cannot be read or decoded is a row of NaN (counted in
    :attr:`TopicSeries.unreadable`). ``should_stop()`` is polled before every message: a
    cancelled window returns None (its complete blocks stay cached).
"""

from __future__ import annotations

import math
from collections import OrderedDict
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field, fields, is_dataclass
from typing import Any

import numpy as np

from idrrl_interfaces import arm as ifc
from idrrl_interfaces import cdr_layout
from reel_annotator.errors import ReelError

JOINT_STATE_TYPE = 'sensor_msgs/msg/JointState'
JOINT_QUANTITIES = ('position', 'velocity', 'effort')
MAX_ARRAY_FIELDS = 64
MAX_SEQUENCE_FIELDS = 8
MAX_FIELDS_PER_TOPIC = 2000
BLOCK_SAMPLES = 128
DEFAULT_MAX_SAMPLES = 1024
DEFAULT_CACHE_BYTES = 16 * 2**20
# Topics that are never ticked by default (their fields say nothing about the robot's state).
NOT_BY_DEFAULT = (ifc.CLOCK, ifc.EPISODE_EVENTS, ifc.COMMANDS)
DEFAULT_GENERIC_FIELDS = 6

Step = str | int


@dataclass(frozen=True)
class FieldSpec:
    """One plottable field of one topic.

    ``key`` is its name (unique within the topic, what the picker shows and what is
    remembered); ``group`` the picker's node above it (``'position'`` for a joint position,
    ``'pose.pose.position'`` for ``pose.pose.position.x``, ``''`` for a top-level scalar).
    ``path`` finds the value in a message: attribute names and indexes, or, for a joint
    (``joint`` true), ``(quantity, joint name)``.
    """

    topic: str
    key: str
    group: str
    path: tuple[Step, ...]
    joint: bool = False

    @property
    def label(self) -> str:
        """``'/joint_states joint_2_l position'``: the topic and the field's name."""
        return f'{self.topic} {self.key}'


@dataclass(frozen=True)
class TopicFields:
    """The fields a topic offers (empty with ``note`` saying why: no messages, unknown type)."""

    topic: str
    type_name: str
    count: int
    fields: tuple[FieldSpec, ...]
    note: str = ''

    def by_key(self) -> dict[str, FieldSpec]:
        return {f.key: f for f in self.fields}


# --------------------------------------------------------------------------------------------
# Field discovery
# --------------------------------------------------------------------------------------------

def _is_number(value: Any) -> bool:
    return isinstance(value, bool | int | float | np.number)


def _numeric_array(value: Any) -> bool:
    return isinstance(value, np.ndarray) and value.ndim == 1 and value.dtype.kind in 'biuf'


def _path_key(path: Sequence[Step]) -> str:
    out = ''
    for step in path:
        out += f'[{step}]' if isinstance(step, int) else (f'.{step}' if out else step)
    return out


def _walk_fields(obj: Any, path: tuple[Step, ...], out: list[tuple[tuple[Step, ...], str]]
                 ) -> None:
    """Append ``(path, group)`` of every numeric leaf of a rosbags message."""
    for f in fields(obj):
        name = f.name
        if name.startswith('__') or name.isupper():
            continue  # rosbags lists a type's constants (ROS: UPPER_CASE) among its fields
        here = (*path, name)
        key = _path_key(here)
        if key == 'header.stamp' or key.endswith('.header.stamp'):
            continue  # the x axis is the log time
        value = getattr(obj, name)
        if is_dataclass(value):
            _walk_fields(value, here, out)
        elif _numeric_array(value):
            out.extend(((*here, i), key) for i in range(min(len(value), MAX_ARRAY_FIELDS)))
        elif isinstance(value, list) and value and is_dataclass(value[0]):
            for i, item in enumerate(value[:MAX_SEQUENCE_FIELDS]):
                _walk_fields(item, (*here, i), out)
        elif isinstance(value, list) and value and all(_is_number(v) for v in value):
            out.extend(((*here, i), key) for i in range(min(len(value), MAX_ARRAY_FIELDS)))
        elif _is_number(value):
            out.append((here, _path_key(path)))
        if len(out) >= MAX_FIELDS_PER_TOPIC:
            return


def _joint_fields(topic: str, msg: Any) -> tuple[FieldSpec, ...] | None:
    names = [str(n) for n in getattr(msg, 'name', [])]
    if not names or len(set(names)) != len(names):
        return None  # unnamed or ambiguous joints: fall back to indexes
    out: list[FieldSpec] = []
    for quantity in JOINT_QUANTITIES:
        values = getattr(msg, quantity, None)
        if values is None:
            continue
        for i in range(len(values)):
            if i < len(names):
                out.append(FieldSpec(topic, f'{names[i]} {quantity}', quantity,
                                     (quantity, names[i]), joint=True))
            else:  # more values than names: indexed
                out.append(FieldSpec(topic, f'{quantity}[{i}]', quantity, (quantity, i)))
    return tuple(out)


def fields_of(topic: str, type_name: str, msg: Any, count: int = 0) -> TopicFields:
    """The plottable fields of ``topic`` as its (decoded, rosbags) message ``msg`` has them."""
    if msg is None or not is_dataclass(msg):
        return TopicFields(topic, type_name, count, (), 'not decoded')
    if type_name == JOINT_STATE_TYPE:
        joints = _joint_fields(topic, msg)
        if joints is not None:
            return TopicFields(topic, type_name, count, joints,
                               '' if joints else 'no joint values')
    found: list[tuple[tuple[Step, ...], str]] = []
    _walk_fields(msg, (), found)
    specs = tuple(FieldSpec(topic, _path_key(p), g, p) for p, g in found[:MAX_FIELDS_PER_TOPIC])
    return TopicFields(topic, type_name, count, specs, '' if specs else 'no numeric fields')


def catalog_of(bag: Any, should_stop: Callable[[], bool] = lambda: False
               ) -> dict[str, TopicFields] | None:
    """:class:`TopicFields` of every topic of ``bag``, from each topic's first message
    (decoded through the bag); None if stopped or the bag closed meanwhile."""
    out: dict[str, TopicFields] = {}
    for topic, track in bag.tracks.items():
        if should_stop() or getattr(bag, 'closed', False):
            return None
        if track.count == 0:
            out[topic] = TopicFields(topic, track.type_name, 0, (), 'no messages')
            continue
        try:
            decoded = bag.message(topic, 0)
        except ReelError as err:  # a closed bag
            if getattr(bag, 'closed', False):
                return None
            out[topic] = TopicFields(topic, track.type_name, track.count, (), str(err))
            continue
        if decoded.msg is None:
            out[topic] = TopicFields(topic, track.type_name, track.count, (),
                                     f'not decoded: {decoded.error}')
            continue
        out[topic] = fields_of(topic, track.type_name, decoded.msg, track.count)
    return out


def default_selection(catalog: Mapping[str, TopicFields]) -> list[FieldSpec]:
    """What is ticked at first: the ball's x and y and the joint positions of the arm's
    topics when the bag has them, else the first few fields of the first topic that has
    any (besides ``/clock``, the episode events and the commands)."""
    chosen: list[FieldSpec] = []
    odom = catalog.get(ifc.BALL_ODOM)
    if odom is not None:
        keys = odom.by_key()
        chosen += [keys[k] for k in ('pose.pose.position.x', 'pose.pose.position.y')
                   if k in keys]
    joints = catalog.get(ifc.JOINT_STATES)
    if joints is not None:
        chosen += [f for f in joints.fields if f.group == 'position']
    if chosen:
        return chosen
    for topic, entry in catalog.items():
        if topic not in NOT_BY_DEFAULT and entry.fields:
            return list(entry.fields[:DEFAULT_GENERIC_FIELDS])
    return []


# --------------------------------------------------------------------------------------------
# Extraction
# --------------------------------------------------------------------------------------------

def _follow(obj: Any, path: Sequence[Step]) -> float:
    for step in path:
        obj = obj[step] if isinstance(step, int) else getattr(obj, step)
    return float(obj)


class Extractor:
    """Reads the values of some fields of one topic out of its decoded messages."""

    def __init__(self, specs: Sequence[FieldSpec]) -> None:
        self.specs = tuple(specs)
        self.width = len(self.specs)
        self._paths = [(j, s.path) for j, s in enumerate(self.specs) if not s.joint]
        by_quantity: dict[str, list[tuple[int, str]]] = {}
        for j, s in enumerate(self.specs):
            if s.joint:
                by_quantity.setdefault(str(s.path[0]), []).append((j, str(s.path[1])))
        self._joints = by_quantity
        self._names: list[str] | None = None
        # quantity -> (columns, element index of each column's joint, -1 if absent)
        self._plan: dict[str, tuple[list[int], np.ndarray]] = {}

    def _plan_for(self, names: list[str]) -> None:
        where = {n: i for i, n in enumerate(names)}
        self._plan = {}
        for quantity, cols in self._joints.items():
            self._plan[quantity] = ([j for j, _ in cols],
                                    np.asarray([where.get(n, -1) for _, n in cols], np.int64))
        self._names = names

    def row(self, msg: Any, out: np.ndarray) -> None:
        """Write the values of ``msg`` into ``out`` (float64, ``width``); NaN where absent."""
        out.fill(math.nan)
        for j, path in self._paths:
            try:
                out[j] = _follow(msg, path)
            except (AttributeError, IndexError, KeyError, TypeError, ValueError):
                pass
        if not self._joints:
            return
        names = getattr(msg, 'name', None)
        if not isinstance(names, list):
            return
        if names != self._names:  # the first message, or joints in another order
            self._plan_for(list(names))
        for quantity, (cols, idx) in self._plan.items():
            values = np.asarray(getattr(msg, quantity, ()), dtype=np.float64)
            ok = (idx >= 0) & (idx < values.shape[0])
            if ok.all():
                out[cols] = values[idx]
            elif ok.any():
                out[np.asarray(cols)[ok]] = values[idx[ok]]


# --------------------------------------------------------------------------------------------
# Windows
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class WindowRequest:
    """Decode the ticked fields of ``selection`` (topic -> its fields) in ``[t0_ns, t1_ns]``.

    ``generation`` is the requester's counter: results carry it back so that a stale one
    can be recognised and dropped.
    """

    generation: int
    t0_ns: int
    t1_ns: int
    selection: tuple[tuple[str, tuple[FieldSpec, ...]], ...]
    max_samples: int = DEFAULT_MAX_SAMPLES


@dataclass(frozen=True)
class TopicSeries:
    """The decoded samples of one topic in a window: ``x_s`` (seconds from the bag start,
    float64), one float64 column per field (``columns[key]``)."""

    topic: str
    stamps_ns: np.ndarray
    x_s: np.ndarray
    columns: dict[str, np.ndarray]
    step: int
    first_index: int
    last_index: int
    unreadable: int = 0


@dataclass(frozen=True)
class WindowResult:
    generation: int
    t0_ns: int
    t1_ns: int
    series: dict[str, TopicSeries] = field(default_factory=dict)
    decoded: int = 0
    """Messages decoded for this window (the others came from the block cache)."""


@dataclass(frozen=True)
class CatalogRequest:
    """Read the fields of every topic (:func:`catalog_of`)."""


@dataclass(frozen=True)
class CatalogResult:
    catalog: dict[str, TopicFields]


@dataclass
class _Block:
    stamps: np.ndarray
    values: np.ndarray
    unreadable: int

    @property
    def nbytes(self) -> int:
        return int(self.stamps.nbytes + self.values.nbytes)


def window_at(t_ns: int, start_ns: int, end_ns: int, span_ns: int, lead: float = 0.5
              ) -> tuple[int, int]:
    """The window of ``span_ns`` with ``t_ns`` at ``lead`` of its width (0.5: centred),
    inside ``[start_ns, end_ns]``; the whole bag when it is shorter than ``span_ns``."""
    if end_ns - start_ns <= span_ns:
        return start_ns, end_ns
    t0 = int(t_ns) - round(span_ns * lead)
    t0 = min(max(t0, start_ns), end_ns - span_ns)
    return t0, t0 + span_ns


def window_suits(window: tuple[int, int], t_ns: int, start_ns: int, end_ns: int,
                 margin: float) -> bool:
    """Whether ``t_ns`` is at least ``margin`` (a fraction of the width) inside ``window``;
    at a bag end the window's edge there counts as far away (the window cannot move on)."""
    t0, t1 = window
    inset = round((t1 - t0) * margin)
    low_ok = t_ns >= t0 + inset or (t0 <= start_ns and t_ns >= t0)
    high_ok = t_ns <= t1 - inset or (t1 >= end_ns and t_ns <= t1)
    return (t0 <= start_ns and t1 >= end_ns) or (low_ok and high_ok)


def sample_step(n_messages: int, max_samples: int) -> int:
    """The smallest power of two ``step`` with ``ceil(n / step) <= max_samples``."""
    if max_samples < 1:
        msg = f'max_samples = {max_samples} is invalid: expected >= 1'
        raise ValueError(msg)
    step = 1
    while math.ceil(n_messages / step) > max_samples:
        step *= 2
    return step


class _Cancelled(Exception):
    pass


def _places(specs: Sequence[FieldSpec], layout: cdr_layout.Layout, raw: bytes
            ) -> tuple[list[tuple[int, str] | None], list[tuple[int, int]]]:
    """Where each field is in messages of ``layout`` (None: not in them), and the byte
    ranges that must match for that to hold beyond the layout (the joint names: their order
    maps names to elements)."""
    places: list[tuple[int, str] | None] = []
    names: list[str] | None = None
    ranges: list[tuple[int, int]] = []
    for spec in specs:
        if not spec.joint:
            places.append(layout.find(spec.path))
            continue
        if names is None:
            names = []
            while ('name', len(names)) in layout.strings:
                ranges.append(layout.strings[('name', len(names))])
                names.append(layout.string(raw, ('name', len(names))))
        name = str(spec.path[1])
        places.append(layout.find((spec.path[0], names.index(name))) if name in names
                      else None)
    return places, ranges


class WindowDecoder:
    """Decodes windows of one bag (see the module docstring); used by one thread at a time.

    ``decoded_total`` counts the messages it decoded, by layout or deserialized (a benchmark
    reads it).
    """

    def __init__(self, bag: Any, cache_bytes: int = DEFAULT_CACHE_BYTES,
                 typestore: Any = None,
                 finish: Callable[[WindowResult], Any] | None = None) -> None:
        self.bag = bag
        # Called on each window's result in the decoding thread (e.g. to build the curves'
        # painter paths there); what it returns is the job's result.
        self.finish = finish
        self.origin_ns = int(getattr(bag, 'start_ns', 0))
        self._cache: OrderedDict[tuple[Any, ...], _Block] = OrderedDict()
        self._cache_bytes = 0
        self._cache_limit = max(0, int(cache_bytes))
        self._typestore = typestore
        self.decoded_total = 0
        # Read fields at their byte offsets where messages share a layout (see
        # idrrl_interfaces.cdr_layout); off: deserialize every message (the reference).
        self.use_layout = True

    def _store(self) -> Any:
        if self._typestore is None:
            from idrrl_interfaces.cdr import default_typestore

            self._typestore = default_typestore()
        return self._typestore

    def _block(self, topic: str, type_name: str, extractor: Extractor, step: int, block: int,
               count: int, stamps: np.ndarray, should_stop: Callable[[], bool]) -> _Block:
        key = (topic, tuple(s.key for s in extractor.specs), step, block)
        cached = self._cache.get(key)
        if cached is not None:
            self._cache.move_to_end(key)
            return cached
        first = block * BLOCK_SAMPLES * step
        indexes = range(first, min(count, first + BLOCK_SAMPLES * step), step)
        values = np.full((len(indexes), extractor.width), math.nan)
        store = self._store()
        if type_name in store.fielddefs:
            raws = self._raws(topic, indexes, should_stop)
            done = self._by_layout(type_name, extractor, raws, values)
            todo = [r for r in range(len(indexes)) if not done[r] and raws[r] is not None]
            bad = sum(raw is None for raw in raws)
        else:  # a type learnt from the bag's schema: the bag decodes it
            raws, todo, bad = [], list(range(len(indexes))), 0
        for r in todo:
            if should_stop():
                raise _Cancelled
            try:
                msg = (store.deserialize_cdr(raws[r], type_name) if raws
                       else self.bag.message(topic, indexes[r]).msg)
            except ReelError:
                if getattr(self.bag, 'closed', False):
                    raise _Cancelled from None
                msg = None
            except Exception:  # corrupt CDR raises anything from struct to IndexError
                msg = None
            if msg is None:
                bad += 1
                continue
            extractor.row(msg, values[r])
        self.decoded_total += len(indexes) - bad
        result = _Block(np.asarray(stamps[first:first + len(indexes) * step:step]), values, bad)
        if self._cache_limit:
            self._cache[key] = result
            self._cache_bytes += result.nbytes
            while self._cache_bytes > self._cache_limit and len(self._cache) > 1:
                _, old = self._cache.popitem(last=False)
                self._cache_bytes -= old.nbytes
        return result

    def _raws(self, topic: str, indexes: range, should_stop: Callable[[], bool]
              ) -> list[bytes | None]:
        """The CDR bytes of the messages (None: unreadable); the bag's lock is held only
        for each read."""
        out: list[bytes | None] = []
        for i in indexes:
            if should_stop():
                raise _Cancelled
            try:
                out.append(self.bag.raw(topic, i)[1])
            except ReelError:
                if getattr(self.bag, 'closed', False):
                    raise _Cancelled from None
                out.append(None)
        return out

    def _by_layout(self, type_name: str, extractor: Extractor, raws: list[bytes | None],
                   values: np.ndarray) -> np.ndarray:
        """Fill the rows of ``values`` whose message has the layout of the first readable
        one, reading the fields at their byte offsets (:mod:`idrrl_interfaces.cdr_layout`);
        returns which rows were filled (the others need a full decode)."""
        done = np.zeros(len(raws), dtype=bool)
        first = next((raw for raw in raws if raw is not None), None)
        if first is None or not self.use_layout:
            return done
        try:
            layout = cdr_layout.layout_of(self._store(), type_name, first)
        except cdr_layout.Unsupported:
            return done
        places, names = _places(extractor.specs, layout, first)
        rows: list[int] = []
        same_size: list[bytes] = []
        for r, raw in enumerate(raws):
            if raw is not None and len(raw) == layout.size:
                rows.append(r)
                same_size.append(raw)
        if not rows:
            return done
        stacked = cdr_layout.stack(same_size, layout.size)
        ok = cdr_layout.same_layout(stacked, layout, first, names)
        which = np.asarray(rows)[ok]
        values[which] = cdr_layout.read_columns(stacked[ok], places)
        done[which] = True
        return done

    def run(self, job: CatalogRequest | WindowRequest, should_stop: Callable[[], bool]
            ) -> CatalogResult | WindowResult | None:
        """Do one job of the plot's worker (None: stopped, or the bag closed)."""
        if isinstance(job, CatalogRequest):
            catalog = catalog_of(self.bag, should_stop)
            return None if catalog is None else CatalogResult(catalog)
        result = self.decode(job, should_stop)
        if result is None or self.finish is None:
            return result
        return self.finish(result)

    def decode(self, request: WindowRequest, should_stop: Callable[[], bool] = lambda: False
               ) -> WindowResult | None:
        """The samples of ``request`` (None if ``should_stop()`` said so, or the bag closed)."""
        before = self.decoded_total
        out: dict[str, TopicSeries] = {}
        try:
            for topic, specs in request.selection:
                track = self.bag.tracks.get(topic)
                if track is None or not specs:
                    continue
                out[topic] = self._series(track, specs, request, should_stop)
        except _Cancelled:
            return None
        return WindowResult(request.generation, request.t0_ns, request.t1_ns, out,
                            self.decoded_total - before)

    def _series(self, track: Any, specs: Iterable[FieldSpec], request: WindowRequest,
                should_stop: Callable[[], bool]) -> TopicSeries:
        specs = tuple(specs)
        stamps = track.stamps_ns
        lo = int(np.searchsorted(stamps, request.t0_ns, side='left'))
        hi = int(np.searchsorted(stamps, request.t1_ns, side='right'))
        step = sample_step(hi - lo, request.max_samples)
        first_sample = -(-lo // step)
        last_sample = (hi - 1) // step  # inclusive; < first_sample when the window is empty
        extractor = Extractor(specs)
        parts: list[_Block] = []
        if last_sample >= first_sample:
            for block in range(first_sample // BLOCK_SAMPLES, last_sample // BLOCK_SAMPLES + 1):
                parts.append(self._block(track.name, track.type_name, extractor, step, block,
                                         track.count, stamps, should_stop))
        if parts:
            start = first_sample - (first_sample // BLOCK_SAMPLES) * BLOCK_SAMPLES
            n = last_sample - first_sample + 1
            all_stamps = np.concatenate([p.stamps for p in parts])[start:start + n]
            values = np.concatenate([p.values for p in parts])[start:start + n]
            bad = sum(p.unreadable for p in parts)
        else:
            all_stamps = np.zeros(0, np.int64)
            values = np.zeros((0, len(specs)))
            bad = 0
        x_s = (all_stamps - self.origin_ns) / 1e9
        columns = {s.key: np.ascontiguousarray(values[:, j]) for j, s in enumerate(specs)}
        return TopicSeries(track.name, all_stamps, x_s, columns, step,
                           first_sample * step, last_sample * step, bad)
