"""Finished conditions of an experiment, kept on disk so that a long run can resume.

The code reading's figures run for hours per condition (Fig 4.10: ~4 h per condition of 20
runs on two cores), longer than a machine may stay up. ``run_experiment`` saves each
condition's result as it finishes, under ``OUT/conditions/``; ``idrrl-experiment ... --resume``
loads the ones whose settings match and runs only the rest. The results are the same as an
uninterrupted run's: each condition is seeded on its own (``settings.seed``), not by what ran
before it.

A file holds the condition's :class:`TrainingLog` (every array field, the collision metrics,
the visit counts of a ``count_states`` experiment), its learning time, and a fingerprint of
everything that decides the result: the experiment's domain, Q-learning settings, episode
limit, environment arguments and evaluations; the condition; the runs, episodes, seed,
demonstration sets and IDRRL settings. A file whose fingerprint differs is refused, naming the
fields, rather than mixed into a summary of other settings. The project's commit is recorded
too; a different one only prints a note, as most commits do not change what a run learns.
No pickle: numpy arrays and JSON text.
"""

from __future__ import annotations

import dataclasses
import json
import re
import subprocess
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from idrrl_learner.atomic import atomic_open
from idrrl_learner.config import to_flat_dict
from idrrl_learner.errors import IdrrlError

if TYPE_CHECKING:
    from idrrl_learner.experiments.execute import RunSettings
    from idrrl_learner.experiments.registry import Condition, Experiment
    from idrrl_learner.runner import TrainingLog

FORMAT = 1


class CheckpointError(IdrrlError):
    """A saved condition cannot be read, or was made with other settings."""


def directory(settings: RunSettings) -> Path:
    return settings.out / 'conditions'


def slug(label: str, lower: bool = True) -> str:
    """A condition label as a file name: runs of other characters become one '-' (kept in
    its case with ``lower=False``, for names a person reads, such as TensorBoard's runs)."""
    name = re.sub(r'[^A-Za-z0-9]+', '-', label).strip('-') or 'condition'
    return name.lower() if lower else name


def path_for(settings: RunSettings, index: int, cond: Condition) -> Path:
    return directory(settings) / f'{index:02d}-{slug(cond.label)}.npz'


def mismatch(saved: dict[str, str], now: dict[str, str]) -> tuple[list[str], str]:
    """The fingerprint fields that differ (sorted) and the first three as 'k: saved .., now
    ..' text; ([], '') when the two match."""
    differ = sorted(k for k in set(now) | set(saved) if now.get(k) != saved.get(k))
    details = '; '.join(f'{k}: saved {saved.get(k)!r}, now {now.get(k)!r}' for k in differ[:3])
    return differ, details


def fingerprint(exp: Experiment, cond: Condition, settings: RunSettings) -> dict[str, str]:
    """What decides a condition's result, as strings (compared field by field)."""
    every = exp.eval_every if settings.eval_every is None else settings.eval_every
    return {
        'experiment': exp.name,
        'reading': exp.reading,
        'domain': exp.domain,
        'q': json.dumps(to_flat_dict(exp.q), sort_keys=True),
        'max_episode_steps': str(exp.max_episode_steps),
        'env_kwargs': repr(exp.env_kwargs),
        'count_states': str(exp.count_states),
        'eval_every': str(every),
        'condition': repr(cond),
        'runs': str(settings.runs),
        'episodes': str(settings.episodes),
        'seed': str(settings.seed),
        'demo_sets': str(settings.demo_sets),
        'quick': str(settings.quick),
        'idrrl': ('' if settings.idrrl is None
                  else json.dumps(to_flat_dict(settings.idrrl), sort_keys=True)),
    }


def _commit() -> str:
    try:
        out = subprocess.run(['git', 'rev-parse', 'HEAD'], capture_output=True, text=True,
                             timeout=10, cwd=Path(__file__).resolve().parent, check=False)
    except (OSError, subprocess.SubprocessError):
        return ''
    return out.stdout.strip() if out.returncode == 0 else ''


def save(path: Path, log: TrainingLog, seconds: float, fp: dict[str, str]) -> None:
    """Write one finished condition (atomically: a killed run leaves no half-written file)."""
    arrays: dict[str, np.ndarray] = {}
    for f in dataclasses.fields(log):
        value = getattr(log, f.name)
        if isinstance(value, np.ndarray):
            arrays[f'log.{f.name}'] = value
    meta = {'format': FORMAT, 'kind': type(log).__name__, 'seconds': seconds,
            'collisions': log.collisions, 'fingerprint': fp, 'commit': _commit()}
    arrays['meta'] = np.array(json.dumps(meta, default=_json_default))
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_open(path, 'wb', overwrite=True) as fh:
        # allow_pickle spelled out (its default): no array name can then be taken for it.
        np.savez_compressed(fh, allow_pickle=True, **arrays)


def _json_default(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f'not JSON serialisable: {type(o).__name__}')


def load(path: Path, fp: dict[str, str]) -> tuple[TrainingLog, float]:
    """The condition saved at ``path``, if it was made with the settings ``fp``."""
    from idrrl_learner.experiments.visits import VisitLog
    from idrrl_learner.runner import TrainingLog

    try:
        with np.load(path, allow_pickle=False) as data:
            meta = json.loads(str(data['meta']))
            arrays = {k[len('log.'):]: data[k] for k in data.files if k.startswith('log.')}
    except (OSError, ValueError, KeyError, json.JSONDecodeError) as err:
        msg = f'{path}: not a saved condition ({err}); delete it to run the condition again'
        raise CheckpointError(msg) from None
    if meta.get('format') != FORMAT:
        msg = f'{path}: format {meta.get("format")!r}, expected {FORMAT}'
        raise CheckpointError(msg)
    differ, details = mismatch(meta.get('fingerprint', {}), fp)
    if differ:
        msg = (f'{path} was made with other settings ({", ".join(differ)}: {details}); '
               'run without --resume, or with another --out, to start again')
        raise CheckpointError(msg)
    cls = VisitLog if meta.get('kind') == 'VisitLog' else TrainingLog
    names = {f.name for f in dataclasses.fields(cls)}
    missing = sorted(f.name for f in dataclasses.fields(cls)
                     if f.default is dataclasses.MISSING and f.name not in arrays)
    if missing:
        msg = f'{path}: the saved log lacks {", ".join(missing)}'
        raise CheckpointError(msg)
    log = cls(**{k: v for k, v in arrays.items() if k in names})
    log.collisions = meta.get('collisions')
    commit, now = meta.get('commit', ''), _commit()
    if commit and now and commit != now:
        print(f'idrrl-experiment: note: {path.name} was saved at commit {commit[:10]}, '
              f'this is {now[:10]}', file=sys.stderr, flush=True)
    return log, float(meta['seconds'])
