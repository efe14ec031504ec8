"""Configuration dataclasses, one per algorithm.

Each field carries its documentation in ``metadata['help']`` so the same objects feed the
command line (``idrrl-experiment``), ROS parameters (dotted names such as ``q.alpha``) and
tests. Every config validates itself on construction and raises :class:`ConfigError`
naming the offending field and value.
"""

from __future__ import annotations

import dataclasses
import math
import typing
from dataclasses import dataclass
from typing import Any

from idrrl_common.validation import doc as _doc
from idrrl_common.validation import is_int as _is_int
from idrrl_common.validation import is_real as _is_real
from idrrl_common.validation import require as _require
from idrrl_learner.errors import ConfigError

# Type checks come first in each condition (``and`` short-circuits), so a float where an int
# belongs (16.0 tilings would yield float tile "indices") or a string where a number belongs is
# refused here, naming the field, instead of failing later inside numpy.


@dataclass(frozen=True)
class TileCodingConfig:
    """Tile coding (CMAC) per Alg. 2 of the thesis."""

    n_tilings: int = _doc('Number of overlapping tilings n; each update steps alpha/n.',
                          default=16)
    intervals: int = _doc('Tiles per state variable in one tiling, i.e. 1/g for the '
                          'generalisation factor g (thesis: 10 for Mountain Car).', default=10)
    memory_size: int = _doc('Largest weight table, in rows of n_actions weights. A space whose '
                            'tiles do not fit is hashed into this many rows.', default=2**20)
    hash_seed: int = _doc('Seed of the tile hash (used only when a space is hashed).',
                          default=0)
    weight_dtype: str = _doc("Weight precision: 'float64' or 'float32' (halves memory).",
                             default='float64')
    widths: str = _doc("Absolute tile widths, one per state variable, comma-separated (e.g. "
                       "'0.025,0.025,0.03125'): tiles of these sizes from the origin, over an "
                       "unbounded space (nothing clipped), always hashed into memory_size rows, "
                       "as the thesis author's code tiles its arm ('resolution'). Empty: "
                       "'intervals' tiles over the state box. Used only by levels fed the raw "
                       'state (Q-learning, the raw top level of the code reading).', default='')

    def __post_init__(self) -> None:
        _require(_is_int(self.n_tilings) and self.n_tilings >= 1, 'n_tilings', self.n_tilings,
                 'a positive integer')
        _require(_is_int(self.intervals) and self.intervals >= 1, 'intervals', self.intervals,
                 'a positive integer')
        _require(_is_int(self.memory_size) and self.memory_size >= self.n_tilings,
                 'memory_size', self.memory_size, f'at least n_tilings = {self.n_tilings}')
        _require(_is_int(self.hash_seed) and self.hash_seed >= 0, 'hash_seed', self.hash_seed,
                 'a non-negative integer')
        _require(self.weight_dtype in ('float64', 'float32'), 'weight_dtype',
                 self.weight_dtype, "'float64' or 'float32'")
        _require(isinstance(self.widths, str), 'widths', self.widths,
                 "a string of comma-separated widths ('' for none)")
        self.width_values()  # validates

    def width_values(self) -> tuple[float, ...]:
        """The parsed :attr:`widths` (empty tuple if none); ConfigError names a bad entry."""
        text = self.widths.strip()
        if not text:
            return ()
        out = []
        for i, part in enumerate(text.split(',')):
            try:
                value = float(part)
            except ValueError:
                value = math.nan
            _require(math.isfinite(value) and value > 0.0, f'widths[{i}]', part.strip(),
                     'a finite width > 0')
            out.append(value)
        return tuple(out)


READINGS = ('text', 'code')
TOP_LEVELS = ('codes', 'raw')
LEVEL_BOXES = ('demos', 'corners')
"""The two readings of the thesis: ``'text'`` (what the thesis's text says, the project's
defaults) and ``'code'`` (what the thesis author's public code, GitHub ``curranw/Core``, does
where it differs from the text). A config class with a ``reading`` field lists in
``READING_BUNDLES`` the fields the ``'code'`` reading sets; :func:`from_flat_dict` applies the
bundle first and then every value given explicitly, so each field stays overridable."""


def _check_reading(reading: object) -> None:
    _require(isinstance(reading, str) and reading in READINGS, 'reading', reading,
             f'one of {", ".join(READINGS)}')


@dataclass(frozen=True)
class QLearningConfig:
    """Q-learning with epsilon-greedy exploration (Eq. 2.5, Alg. 1)."""

    READING_BUNDLES: typing.ClassVar[dict[str, dict[str, Any]]] = {
        'text': {},
        # QTiles.cpp of the author's code: a tile seen for the first time gets U[0, 1/32] per
        # action, and the TD target bootstraps from s' also after a terminal transition.
        'code': {'init_high': 1.0 / 32.0, 'bootstrap_terminal': True},
    }

    alpha: float = _doc('Learning rate (thesis Sec 4.4.3: 0.1).', default=0.1)
    gamma: float = _doc('Discount factor (thesis: 0.99).', default=0.99)
    epsilon: float = _doc('Exploration rate of epsilon-greedy (not given by the thesis for '
                          'these domains).', default=0.1)
    tiles: TileCodingConfig = _doc('Tile coding of the value function.',
                                   default_factory=TileCodingConfig)
    init_high: float = _doc(
        'Initial weights: every weight of a tile starts uniform in [0, init_high] (the '
        "author's code: 1/32, drawn when the tile is first seen); 0 starts every weight at 0 "
        '(the text).', default=0.0)
    bootstrap_terminal: bool = _doc(
        'Bootstrap the TD target from s\' also after a terminal transition (the author\'s '
        'code); False gives a terminal s\' no future (the text, Alg. 1).', default=False)
    operator: str = _doc(
        "The operator whose target each update moves toward. 'bellman': "
        "r + gamma max_b Q(s', b) (Q-learning, the thesis). Beyond the thesis, the "
        'gap-increasing operators of Bellemare et al. (AAAI 2016) for small time steps, where '
        "one step changes the state (and its tiles) too little to tell the actions apart: "
        "'consistent': where s' has the same tiles as s at every level in use, bootstrap from "
        "Q(s', a) of the action taken instead of the max; 'al': advantage learning (Baird), "
        "the Bellman target minus gap_kappa (V(s) - Q(s, a)); 'pal': persistent advantage "
        "learning, the larger of the 'al' target and the Bellman target minus "
        "gap_kappa (V(s') - Q(s', a)).", default='bellman')
    gap_kappa: float = _doc("The weight of the action gap in 'al' and 'pal' (Bellemare et "
                            'al.: 0.9), in [0, 1).', default=0.9)
    traces: str = _doc(
        "Eligibility traces (Watkins's Q(lambda)): 'none' learns one step at a time (the "
        "thesis's Alg. 1); 'accumulating' adds 1 to the trace of each tile of s and the action "
        "taken (the author's QTiles e_update, used on the maze); 'replacing' sets it to 1. "
        'Traces decay by gamma * trace_lambda after each step while the actions are greedy, '
        'are cut to 0 after an exploratory action and at the end of an episode, and are '
        'dropped below trace_min.', default='none')
    trace_lambda: float = _doc("Lambda of the traces, in [0, 1) (the author's maze: 0.5); "
                               "unused with traces 'none'.", default=0.5)
    trace_min: float = _doc("A trace below this is dropped (the author's code: 0.01); > 0.",
                            default=0.01)
    reading: str = _doc("Which reading's bundle of defaults this config was built from: "
                        "'text' (the thesis's text) or 'code' (the author's code: init_high "
                        '1/32, bootstrap_terminal). Fields given explicitly override it.',
                        default='text')

    OPERATORS: typing.ClassVar[tuple[str, ...]] = ('bellman', 'consistent', 'al', 'pal')
    TRACES: typing.ClassVar[tuple[str, ...]] = ('none', 'accumulating', 'replacing')

    def __post_init__(self) -> None:
        _check_reading(self.reading)
        _require(isinstance(self.operator, str) and self.operator in self.OPERATORS,
                 'operator', self.operator, f'one of {", ".join(self.OPERATORS)}')
        _require(_is_real(self.gap_kappa) and 0.0 <= self.gap_kappa < 1.0, 'gap_kappa',
                 self.gap_kappa, 'a value in [0, 1)')
        _require(_is_real(self.init_high) and math.isfinite(self.init_high)
                 and self.init_high >= 0.0, 'init_high', self.init_high, 'a finite value >= 0')
        _require(isinstance(self.bootstrap_terminal, bool), 'bootstrap_terminal',
                 self.bootstrap_terminal, 'a bool')
        _require(_is_real(self.alpha) and 0.0 < self.alpha <= 1.0, 'alpha', self.alpha,
                 'a value in (0, 1]')
        _require(_is_real(self.gamma) and 0.0 <= self.gamma <= 1.0, 'gamma', self.gamma,
                 'a value in [0, 1]')
        _require(_is_real(self.epsilon) and 0.0 <= self.epsilon <= 1.0, 'epsilon',
                 self.epsilon, 'a value in [0, 1]')
        _require(isinstance(self.traces, str) and self.traces in self.TRACES, 'traces',
                 self.traces, f'one of {", ".join(self.TRACES)}')
        _require(_is_real(self.trace_lambda) and 0.0 <= self.trace_lambda < 1.0,
                 'trace_lambda', self.trace_lambda, 'a value in [0, 1)')
        _require(_is_real(self.trace_min) and 0.0 < self.trace_min < 1.0, 'trace_min',
                 self.trace_min, 'a value in (0, 1)')


@dataclass(frozen=True)
class DRRLConfig:
    """Dimensionality-reduced RL in one fixed d-dimensional projection (Alg. 3)."""

    q: QLearningConfig = _doc('The Q-learner run in the projected space.',
                              default_factory=QLearningConfig)
    d: int = _doc('Dimension of the projection, 1..n.', default=2)
    level_box: str = _doc("Box tiled in the projection: 'demos' or 'corners' (see "
                          'IDRRLConfig.level_box).', default='demos')
    level_intervals: int = _doc("Intervals per code component; 0 takes the Q-learning "
                                "tiling's (the author's code: 4).", default=0)
    standardize: bool = _doc('Standardise the states before fitting the reducer (see '
                             'IDRRLConfig.standardize).', default=True)
    reading: str = _doc("'text' or 'code' (corner box, 4 intervals, unstandardised, and "
                        'q.reading); fields given explicitly override it.', default='text')

    READING_BUNDLES: typing.ClassVar[dict[str, dict[str, Any]]] = {
        'text': {},
        'code': {'level_box': 'corners', 'level_intervals': 4, 'standardize': False,
                 'q.reading': 'code'},
    }

    def __post_init__(self) -> None:
        _require(_is_int(self.d) and self.d >= 1, 'd', self.d, 'a dimension >= 1')
        _check_reading(self.reading)
        _require(self.level_box in LEVEL_BOXES, 'level_box', self.level_box,
                 f'one of {", ".join(LEVEL_BOXES)}')
        _require(_is_int(self.level_intervals) and self.level_intervals >= 0,
                 'level_intervals', self.level_intervals, 'an integer >= 0')
        _require(isinstance(self.standardize, bool), 'standardize', self.standardize, 'a bool')


@dataclass(frozen=True)
class IDRRLConfig:
    """Iterative DRRL with Q-Value Reuse (Alg. 4, Eq. 4.1, Sec 4.3.3).

    The switching test, once per episode in a level with ``d`` dimensions, after ``k``
    episodes in it (``k`` counts the episode just ended): the episode *passes* when its
    fraction f of unchanged greedy actions is ``>= convergence_threshold`` (``>`` with
    ``convergence_strict``); it *counts* when it passes or ``k > count_cap`` (a cap of 0 is
    off), and only if ``k > min_episodes_factor * d`` and ``k >= min_episodes_per_dim``. The
    learner moves to d + 1 after ``streak`` consecutive counting episodes, or when
    ``k >= max_episodes_per_dim`` (0 is off); ``k`` and the streak restart at 0 in the new
    level. The text's rule (Alg. 4) is f >= 0.9 once; the author's code at HEAD is f > 0.9 for 5
    consecutive episodes, counted only after 50 d episodes and regardless of f after 250.
    """

    READING_BUNDLES: typing.ClassVar[dict[str, dict[str, Any]]] = {
        'text': {},
        # LearningAlgorithms/QTilesReuse/src/QTilesReuse.cpp at the repository's HEAD
        # (2017-04-14); PCAInterface for the unstandardised PCA.
        'code': {'convergence_strict': True, 'min_episodes_factor': 50, 'count_cap': 250,
                 'streak': 5, 'r_max': 0.0, 'top_level': 'raw', 'level_box': 'corners',
                 'level_intervals': 4, 'standardize': False, 'q.reading': 'code'},
    }

    q: QLearningConfig = _doc('The Q-learner run in each dimension.',
                              default_factory=QLearningConfig)
    convergence_threshold: float = _doc(
        'Move to d+1 after an episode in which at least this fraction of steps left the '
        'greedy action unchanged by the update (thesis: 0.9).', default=0.9)
    min_episodes_per_dim: int = _doc(
        'Episodes to spend in a dimension before the convergence test may move on '
        '(thesis rule: 1, i.e. test after every episode).', default=1)
    max_episodes_per_dim: int = _doc(
        'Move on after this many episodes in a dimension even if not converged; 0 means '
        'no limit (thesis rule).', default=0)
    r_max: float | None = _doc(
        'Optimism added to each frozen source Q (Sec 4.3.3). None takes the domain\'s '
        'largest one-step reward; 0 disables it.', default=None)
    start_dim: int = _doc('Dimension to start in (thesis: 1).', default=1)
    plateau_window: int = _doc(
        'Plateau rule (not the thesis\'s; 0 = off): also require that learning in the '
        'current dimension has levelled off, i.e. the mean return of the last plateau_window '
        'episodes has not beaten its best value so far by plateau_tolerance for '
        'plateau_patience episodes.', default=0)
    plateau_patience: int = _doc(
        'Plateau rule: episodes without improvement of the windowed mean return.', default=50)
    plateau_tolerance: float = _doc(
        'Plateau rule: an improvement counts if the windowed mean return beats its best so '
        'far by more than this fraction of |best|.', default=0.05)
    convergence_strict: bool = _doc(
        'Pass the test only when the unchanged fraction is strictly above the threshold '
        "(the author's code: > 0.90); False: at or above it (the text).", default=False)
    min_episodes_factor: int = _doc(
        "An episode counts only when the level's episode counter k exceeds this times d "
        "(the author's code: 50; 0 = off).", default=0)
    count_cap: int = _doc(
        "An episode also counts, whatever its fraction, when k exceeds this (the author's "
        'code: 250; 0 = off).', default=0)
    streak: int = _doc(
        "Consecutive counting episodes needed to move up (the author's code: 5; the text: 1).",
        default=1)
    top_level: str = _doc(
        "Input of the level d = n: 'codes' (the reducer's n codes, tiled like the lower "
        "levels; the text) or 'raw' (the raw state over the domain's state box with the "
        "Q-learning tiling; the author's code).", default='codes')
    level_box: str = _doc(
        "Box tiled by the levels d < n: 'demos' (the codes of the demonstrations plus the "
        "reducer's margin; states outside are clipped) or 'corners' (the bounding box of the "
        "codes of the 2^n corners of the domain's state box; the author's code).",
        default='demos')
    level_intervals: int = _doc(
        "Intervals per code component of the levels d < n; 0 takes the Q-learning tiling's "
        "(the author's code: 4). The number of tilings is always the Q-learning tiling's.",
        default=0)
    standardize: bool = _doc(
        'Standardise each state variable before fitting PCA or the random projection (the '
        "project's reading of the text); False fits them on the raw states (the author's "
        'code).', default=True)
    reading: str = _doc("Which reading's bundle of defaults this config was built from: "
                        "'text' or 'code' (the author's code: the switching rule "
                        '> 0.9 x 5 after 50 d, forced after 250; no R_max; raw top level; '
                        'corner boxes of 4 intervals; unstandardised PCA; and q.reading). '
                        'Fields given explicitly override it.', default='text')

    def __post_init__(self) -> None:
        _check_reading(self.reading)
        _require(isinstance(self.convergence_strict, bool), 'convergence_strict',
                 self.convergence_strict, 'a bool')
        _require(_is_int(self.min_episodes_factor) and self.min_episodes_factor >= 0,
                 'min_episodes_factor', self.min_episodes_factor, 'an integer >= 0 (0: off)')
        _require(_is_int(self.count_cap) and self.count_cap >= 0, 'count_cap',
                 self.count_cap, 'an integer >= 0 (0: off)')
        _require(_is_int(self.streak) and self.streak >= 1, 'streak', self.streak,
                 'an integer >= 1')
        _require(self.top_level in TOP_LEVELS, 'top_level', self.top_level,
                 f'one of {", ".join(TOP_LEVELS)}')
        _require(self.level_box in LEVEL_BOXES, 'level_box', self.level_box,
                 f'one of {", ".join(LEVEL_BOXES)}')
        _require(_is_int(self.level_intervals) and self.level_intervals >= 0,
                 'level_intervals', self.level_intervals, 'an integer >= 0 (0: the Q tiling\'s)')
        _require(isinstance(self.standardize, bool), 'standardize', self.standardize, 'a bool')
        _require(_is_int(self.plateau_window) and self.plateau_window >= 0, 'plateau_window',
                 self.plateau_window, 'an integer >= 0 (0: off)')
        _require(_is_int(self.plateau_patience) and self.plateau_patience >= 1,
                 'plateau_patience', self.plateau_patience, 'an integer >= 1')
        _require(_is_real(self.plateau_tolerance) and math.isfinite(self.plateau_tolerance)
                 and self.plateau_tolerance >= 0.0, 'plateau_tolerance',
                 self.plateau_tolerance, 'a finite fraction >= 0')
        _require(_is_real(self.convergence_threshold)
                 and 0.0 < self.convergence_threshold <= 1.0, 'convergence_threshold',
                 self.convergence_threshold, 'a fraction in (0, 1]')
        _require(_is_int(self.min_episodes_per_dim) and self.min_episodes_per_dim >= 1,
                 'min_episodes_per_dim', self.min_episodes_per_dim, 'an integer >= 1')
        _require(_is_int(self.max_episodes_per_dim)
                 and (self.max_episodes_per_dim == 0
                      or self.max_episodes_per_dim >= self.min_episodes_per_dim),
                 'max_episodes_per_dim', self.max_episodes_per_dim,
                 f'0 (no limit) or >= min_episodes_per_dim = {self.min_episodes_per_dim}')
        _require(self.r_max is None or (_is_real(self.r_max) and math.isfinite(self.r_max)),
                 'r_max', self.r_max, 'None or a finite number')
        _require(_is_int(self.start_dim) and self.start_dim >= 1, 'start_dim', self.start_dim,
                 'a dimension >= 1')


# --- one mechanism for CLI flags, ROS parameters and checkpoints -------------------------

def _field_types(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def to_flat_dict(cfg: Any, prefix: str = '') -> dict[str, Any]:
    """Flatten a (nested) config into ``{'q.alpha': 0.1, ...}``."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(cfg):
        value = getattr(cfg, f.name)
        key = prefix + f.name
        if dataclasses.is_dataclass(value):
            out.update(to_flat_dict(value, key + '.'))
        else:
            out[key] = value
    return out


def from_flat_dict(cls: type, values: dict[str, Any], prefix: str = '') -> Any:
    """Build ``cls`` from dotted keys; unknown keys raise ConfigError naming them."""
    known = set(flat_fields(cls))
    unknown = sorted(k[len(prefix):] for k in values
                     if k.startswith(prefix) and k[len(prefix):] not in known)
    if prefix == '' and unknown:
        msg = f'unknown {cls.__name__} field(s): {", ".join(unknown)}'
        raise ConfigError(msg)
    values = _with_reading_bundle(cls, values, prefix)
    kwargs: dict[str, Any] = {}
    types = _field_types(cls)
    for f in dataclasses.fields(cls):
        key = prefix + f.name
        ftype = types[f.name]
        if isinstance(ftype, type) and dataclasses.is_dataclass(ftype):
            kwargs[f.name] = from_flat_dict(ftype, values, key + '.')
        elif key in values:
            kwargs[f.name] = values[key]
    try:
        return cls(**kwargs)
    except TypeError as err:
        msg = f'cannot build {cls.__name__} from {kwargs!r}: {err}'
        raise ConfigError(msg) from err


def _with_reading_bundle(cls: type, values: dict[str, Any], prefix: str) -> dict[str, Any]:
    """``values`` under the defaults of the reading they name (``prefix + 'reading'``), if any.

    The bundle comes first and every value given explicitly after it, so a field of the bundle
    stays overridable one by one. An unknown reading is refused by the class itself.
    """
    bundles = getattr(cls, 'READING_BUNDLES', None)
    reading = values.get(prefix + 'reading')
    if not bundles or reading not in bundles:
        return values
    return {**{prefix + k: v for k, v in bundles[reading].items()}, **values}


def reading_keys(cls: type, values: dict[str, Any], prefix: str = '') -> set[str]:
    """Dotted names that the readings named in ``values`` set (nested bundles included)."""
    out: set[str] = set()
    merged = _with_reading_bundle(cls, values, prefix)
    bundles = getattr(cls, 'READING_BUNDLES', None)
    reading = merged.get(prefix + 'reading')
    if bundles and reading in bundles:
        out |= {prefix + k for k in bundles[reading]}
    types = _field_types(cls)
    for f in dataclasses.fields(cls):
        if dataclasses.is_dataclass(types[f.name]):
            out |= reading_keys(types[f.name], merged, prefix + f.name + '.')
    return out


def for_reading(cls: type, reading: str, **overrides: Any) -> Any:
    """``cls`` with the defaults of ``reading`` ('text' or 'code'), then dotted ``overrides``.

    ``for_reading(IDRRLConfig, 'code', r_max=100.0)`` is the author's-code IDRRL with the
    text's optimism put back; nested fields are given as ``**{'q.alpha': 0.2}``.
    """
    _check_reading(reading)
    flat: dict[str, Any] = {'reading': reading}
    for key, value in overrides.items():
        # A nested config given whole (tiles=TileCodingConfig(...)) is all its fields.
        if dataclasses.is_dataclass(value) and not isinstance(value, type):
            flat.update(to_flat_dict(value, key + '.'))
        else:
            flat[key] = value
    return from_flat_dict(cls, flat)


def flat_fields(cls: type, prefix: str = '') -> dict[str, tuple[Any, Any, str]]:
    """Dotted name -> (type, default, help) for every leaf field of a config class."""
    out: dict[str, tuple[Any, Any, str]] = {}
    types = _field_types(cls)
    defaults = cls()
    for f in dataclasses.fields(cls):
        ftype = types[f.name]
        key = prefix + f.name
        if isinstance(ftype, type) and dataclasses.is_dataclass(ftype):
            out.update(flat_fields(ftype, key + '.'))
        else:
            out[key] = (ftype, getattr(defaults, f.name), f.metadata.get('help', ''))
    return out


def add_arguments(parser: Any, cls: type, prefix: str = '') -> None:
    """Add ``--q.alpha``-style flags for every field of ``cls`` to an argparse parser."""
    for key, (ftype, default, help_text) in flat_fields(cls).items():
        conv = _converter(ftype)
        parser.add_argument(f'--{prefix}{key}', dest=f'{prefix}{key}', type=conv,
                            default=None, help=f'{help_text} (default: {default!r})')


def from_arguments(cls: type, namespace: Any, prefix: str = '') -> Any:
    """Build ``cls`` from the flags added by :func:`add_arguments` (unset flags keep defaults)."""
    values = {key: getattr(namespace, prefix + key) for key in flat_fields(cls)
              if getattr(namespace, prefix + key, None) is not None}
    return from_flat_dict(cls, values)


def _converter(ftype: Any) -> Any:
    args = typing.get_args(ftype)
    base = next((a for a in args if a is not type(None)), ftype) if args else ftype
    if base is bool:
        return lambda s: s.lower() in ('1', 'true', 'yes', 'on')
    if base is float and type(None) in args:
        return lambda s: None if s.lower() == 'none' else float(s)
    return base
