"""Save and load learners: weights, tile hashing, reducers, config and a format version.

A checkpoint is one ``.npz`` file (no pickle): ``meta`` holds a JSON document (format version,
agent kind, domain spec, config, learner bookkeeping, exploration RNG state), ``level<j>`` the
weight tables, ``reducer<i>.<key>`` the fitted reducers (one shared, or one per learner). Tile
hashing is rebuilt from the config's ``hash_seed``, so the same rows are addressed after
loading. Writes are atomic (temporary file, fsync, rename): a crash leaves either the old
checkpoint or the new one.
"""

from __future__ import annotations

import json
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from idrrl_learner.agents import DRRLAgent, IDRRLAgent, QLearningAgent, ReuseAgent
from idrrl_learner.atomic import atomic_open
from idrrl_learner.config import (
    DRRLConfig,
    IDRRLConfig,
    QLearningConfig,
    from_flat_dict,
    to_flat_dict,
)
from idrrl_learner.domains.base import DomainSpec
from idrrl_learner.errors import CheckpointError, IdrrlError
from idrrl_learner.reducers import REDUCERS

FORMAT_VERSION = 1
_CONFIGS = {'q': QLearningConfig, 'drrl': DRRLConfig, 'idrrl': IDRRLConfig}


def _spec_to_json(spec: DomainSpec) -> dict[str, Any]:
    return {'name': spec.name, 'state_low': spec.state_low.tolist(),
            'state_high': spec.state_high.tolist(), 'state_names': list(spec.state_names),
            'n_actions': spec.n_actions, 'action_names': list(spec.action_names),
            'max_episode_steps': spec.max_episode_steps, 'r_max': spec.r_max}


def _spec_from_json(d: dict[str, Any]) -> DomainSpec:
    return DomainSpec(d['name'], np.asarray(d['state_low'], dtype=np.float64),
                      np.asarray(d['state_high'], dtype=np.float64), tuple(d['state_names']),
                      int(d['n_actions']), tuple(d['action_names']),
                      int(d['max_episode_steps']), float(d['r_max']))


def _json_scalar(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    msg = f'Object of type {type(o).__name__} is not JSON serializable'
    raise TypeError(msg)


def save_agent(agent: ReuseAgent, path: str | Path, *, overwrite: bool = True) -> Path:
    """Write ``agent`` to ``path`` atomically; returns the path."""
    return write_snapshot(snapshot_agent(agent, copy=False), path, overwrite=overwrite)


class AgentSnapshot:
    """What :func:`save_agent` writes, taken from an agent at one moment: the arrays of the
    file and the reducers' state, to be checked and written later (another thread) while the
    agent goes on learning. With ``copy`` the arrays are the agent's copied; without, its own
    (for an immediate write)."""

    def __init__(self, arrays: dict[str, np.ndarray], reducers: list[tuple[str, dict[str, Any]]],
                 n_levels: int) -> None:
        self.arrays = arrays
        self.reducers = reducers
        self.n_levels = n_levels


def snapshot_agent(agent: ReuseAgent, *, copy: bool = True) -> AgentSnapshot:
    """The agent as :func:`save_agent` writes it (see :class:`AgentSnapshot`)."""
    if agent.kind not in _CONFIGS:
        msg = f'cannot checkpoint agent kind {agent.kind!r}: expected one of {sorted(_CONFIGS)}'
        raise CheckpointError(msg)
    meta = {
        'format_version': FORMAT_VERSION,
        'kind': agent.kind,
        'spec': _spec_to_json(agent.spec),
        'config': to_flat_dict(agent.cfg),  # type: ignore[attr-defined]
        'num_learners': agent.num_learners,
        'seed': agent.seed,
        'dims': agent.dims,
        'level_of': agent.level_of.tolist(),
        'episodes_in_level': agent.episodes_in_level.tolist(),
        'rng_state': agent.rng.bit_generator.state,
        'reducer_kinds': [r.kind for r in agent.reducers],
    }
    take = np.array if copy else np.asarray
    # default=: a seed or config value given as a numpy scalar (np.int64 from np.arange, ...)
    # is written as the plain number it stands for instead of failing the save.
    arrays: dict[str, np.ndarray] = {'meta': np.array(json.dumps(meta, default=_json_scalar))}
    for j, level in enumerate(agent.levels):
        arrays[f'level{j}'] = take(level.weights)
    reducers = []
    for i, reducer in enumerate(agent.reducers):
        state = {key: take(value) for key, value in reducer.state_dict().items()}
        reducers.append((reducer.kind, state))
        for key, value in state.items():
            arrays[f'reducer{i}.{key}'] = value
    for key, value in agent.extra_state().items():
        arrays[f'state.{key}'] = take(value)
    return AgentSnapshot(arrays, reducers, len(agent.levels))


def write_snapshot(snap: AgentSnapshot, path: str | Path, *, overwrite: bool = True) -> Path:
    """Check ``snap`` (:func:`_verify_restorable`) and write it to ``path`` atomically."""
    path = Path(path)
    _verify_restorable(snap, path)
    with atomic_open(path, 'wb', overwrite=overwrite) as fh:
        # allow_pickle spelled out (its default): no array name can then be taken for it.
        np.savez(fh, allow_pickle=True, **snap.arrays)
    return path


def _verify_restorable(snap: AgentSnapshot, path: Path) -> None:
    """CheckpointError if a checkpoint of the agent could not be loaded back, or would load
    an agent that cannot act (non-finite weights): then nothing is written, and the run keeps
    its last good checkpoint.

    The reducers are rebuilt from their state dicts in memory, as :func:`load_agent` does
    (it refuses non-finite entries). The weights are summed first (a table of 10^7 floats in
    milliseconds): a NaN or inf anywhere makes the sum non-finite, and only then is the table
    searched for the first one.
    """
    for i, (kind, state) in enumerate(snap.reducers):
        try:
            REDUCERS[kind].from_state_dict(state)
        except IdrrlError as err:
            msg = (f'not saving checkpoint {path}: reducer {i} ({kind!r}) could not be '
                   f'loaded back: {err}')
            raise CheckpointError(msg) from err
    for j in range(snap.n_levels):
        w = snap.arrays[f'level{j}']
        with np.errstate(over='ignore', invalid='ignore'):
            total = float(np.sum(w))
        if np.isfinite(total) or np.all(np.isfinite(w)):
            continue
        first = tuple(int(k) for k in np.argwhere(~np.isfinite(w))[0])
        msg = (f'not saving checkpoint {path}: level {j} weights hold {w[first]} at {first} '
               f'({int(np.count_nonzero(~np.isfinite(w)))} non-finite of {w.size})')
        raise CheckpointError(msg)


def load_agent(path: str | Path, *, expected_config: Any = None,
               expected_spec: DomainSpec | None = None) -> ReuseAgent:
    """Rebuild an agent from ``path``.

    Raises CheckpointError if the file is missing or corrupt, of another format version, or
    (when given) saved with a different config or domain than expected.
    """
    path = Path(path)
    if not path.is_file():
        msg = f'checkpoint {path} does not exist'
        raise CheckpointError(msg)
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {k: data[k] for k in data.files}
        meta = json.loads(str(arrays.pop('meta')))
    except (OSError, ValueError, KeyError, zipfile.BadZipFile, EOFError) as err:
        msg = f'checkpoint {path} is corrupt or not a checkpoint: {err}'
        raise CheckpointError(msg) from err
    if not isinstance(meta, dict):
        msg = (f'checkpoint {path} is corrupt or not a checkpoint: meta is a JSON '
               f'{type(meta).__name__}, expected an object')
        raise CheckpointError(msg)
    version = meta.get('format_version')
    if version != FORMAT_VERSION:
        msg = (f'checkpoint {path} has format version {version!r}; this build reads version '
               f'{FORMAT_VERSION}')
        raise CheckpointError(msg)
    try:
        return _rebuild(meta, arrays, path, expected_config, expected_spec)
    except CheckpointError:
        raise
    except (IdrrlError, KeyError, TypeError, ValueError) as err:
        msg = f'checkpoint {path} cannot be restored: {err}'
        raise CheckpointError(msg) from err


def _rebuild(meta: dict[str, Any], arrays: dict[str, np.ndarray], path: Path,
             expected_config: Any, expected_spec: DomainSpec | None) -> ReuseAgent:
    kind = meta['kind']
    cfg = from_flat_dict(_CONFIGS[kind], meta['config'])
    spec = _spec_from_json(meta['spec'])
    if expected_config is not None and expected_config != cfg:
        want, got = to_flat_dict(expected_config), to_flat_dict(cfg)
        diff = ', '.join(f'{k}: saved {got.get(k)!r} != expected {want.get(k)!r}'
                         for k in sorted(set(want) | set(got)) if want.get(k) != got.get(k))
        msg = f'checkpoint {path} was saved with another config ({diff or type(cfg).__name__})'
        raise CheckpointError(msg)
    if expected_spec is not None and _spec_to_json(expected_spec) != _spec_to_json(spec):
        msg = f'checkpoint {path} is for domain {spec.name!r}, expected {expected_spec.name!r}'
        raise CheckpointError(msg)
    reducers = []
    for i, reducer_kind in enumerate(meta['reducer_kinds']):
        prefix = f'reducer{i}.'
        state = {k[len(prefix):]: v for k, v in arrays.items() if k.startswith(prefix)}
        reducers.append(REDUCERS[reducer_kind].from_state_dict(state))
    reducer = reducers[0] if len(reducers) == 1 else reducers
    b, seed = int(meta['num_learners']), int(meta['seed'])
    agent: ReuseAgent
    if kind == 'q':
        agent = QLearningAgent(spec, cfg, b, seed)
    elif kind == 'drrl':
        agent = DRRLAgent(spec, cfg, reducer, b, seed)
    else:
        agent = IDRRLAgent(spec, cfg, reducer, b, seed)
    if agent.dims != list(meta['dims']):
        msg = f'checkpoint {path} has levels {meta["dims"]}, the config gives {agent.dims}'
        raise CheckpointError(msg)
    for j, level in enumerate(agent.levels):
        w = arrays.get(f'level{j}')
        if w is None or w.shape != level.weights.shape or w.dtype != level.weights.dtype:
            found = None if w is None else (w.shape, str(w.dtype))
            msg = (f'checkpoint {path}: level {j} weights are {found}, expected '
                   f'{(level.weights.shape, str(level.weights.dtype))}')
            raise CheckpointError(msg)
        level.weights[...] = w
    agent.level_of[...] = np.asarray(meta['level_of'], dtype=np.int64)
    agent.episodes_in_level[...] = np.asarray(meta['episodes_in_level'], dtype=np.int64)
    agent.rng.bit_generator.state = meta['rng_state']
    agent.load_extra_state({k[len('state.'):]: v for k, v in arrays.items()
                            if k.startswith('state.')})
    return agent
