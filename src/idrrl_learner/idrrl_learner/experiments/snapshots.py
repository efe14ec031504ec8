"""A condition part-way: its whole training state, kept every few minutes so that a run
stopped by a reboot or a session's end goes on from where it was instead of from episode 0.

The code reading's Fig 4.10 takes ~5 h for Q-learning and ~8 h for IDRRL on one core, longer
than a session or a machine may stay up; a condition file (experiments/checkpoints.py) is only
written when a condition has finished. ``run_condition`` writes ``OUT/conditions/NN-label
.snapshot`` every ``RunSettings.snapshot_minutes`` (atomically: a killed write leaves the last
one), and ``--resume`` loads it: the agent, the env copies, the observers, the loop's state
(:class:`idrrl_learner.runner.TrainState`) and, on the arm, the evaluations so far. The run
then ends bit for bit as the uninterrupted one would have (tests/test_snapshots.py). The file
goes when the condition's result is saved.

Why pickle, where the rest of the project writes numpy arrays and JSON: a snapshot is the
object graph of a run (an agent with its levels, reducers, generators and traces; each
domain's simulator copies; the visit counter and collision probe that refer to the agent),
and the references between those objects must survive. A hand-written format for every env
and observer would be as large as the classes themselves. A snapshot is a scratch file this
program wrote into the user's own output directory, read back only with ``--resume`` and
only if its fingerprint matches; it is not a result to share (do not load one from others).
"""

from __future__ import annotations

import pickle
import sys
import time
from pathlib import Path
from typing import Any

from idrrl_learner.atomic import atomic_open
from idrrl_learner.errors import IdrrlError
from idrrl_learner.experiments import checkpoints
from idrrl_learner.runner import TrainState

FORMAT = 1
SUFFIX = '.snapshot'


class SnapshotError(IdrrlError):
    """A snapshot cannot be read, or was made with other settings."""


def path_for(condition_path: Path) -> Path:
    """The snapshot beside a condition's result file ``NN-label.npz``."""
    return condition_path.with_suffix(SUFFIX)


class Snapshots:
    """Keeps the state of one condition's run at ``path`` at most every ``every_s`` seconds.

    ``objects`` are what the loop state belongs to (agent, env, observers, ...), pickled
    together with it so that their shared references survive; ``fingerprint`` is the
    condition's (checkpoints.fingerprint), compared on loading.
    """

    def __init__(self, path: Path, fingerprint: dict[str, str], every_s: float,
                 objects: dict[str, Any], *, seconds_before: float = 0.0) -> None:
        if every_s <= 0:
            msg = f'snapshot interval {every_s} s: expected > 0'
            raise SnapshotError(msg)
        self.path = path
        self.fingerprint = fingerprint
        self.every_s = float(every_s)
        self.objects = objects
        self.seconds_before = float(seconds_before)
        self._t0 = time.perf_counter()
        self._next = time.monotonic() + self.every_s
        self.written = 0

    def seconds(self) -> float:
        """Learning time of the condition so far, across the runs it was resumed in."""
        return self.seconds_before + time.perf_counter() - self._t0

    def __call__(self, state: TrainState, **context: Any) -> None:
        if time.monotonic() >= self._next:
            self.save(state, **context)

    def save(self, state: TrainState, **context: Any) -> None:
        payload = {'format': FORMAT, 'fingerprint': self.fingerprint,
                   'seconds': self.seconds(), 'objects': self.objects, 'train': state,
                   'context': context}
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with atomic_open(self.path, 'wb', overwrite=True) as fh:
            pickle.dump(payload, fh, protocol=5)
        self.written += 1
        self._next = time.monotonic() + self.every_s

    def remove(self) -> None:
        self.path.unlink(missing_ok=True)


def load(path: Path, fingerprint: dict[str, str]) -> dict[str, Any]:
    """The snapshot at ``path`` (keys: seconds, objects, train, context), if it was made with
    the settings ``fingerprint``."""
    try:
        with path.open('rb') as fh:
            payload = pickle.load(fh)  # our own scratch file: module docstring
    except (OSError, EOFError, pickle.UnpicklingError, AttributeError, ImportError,
            TypeError, ValueError) as err:
        msg = (f'{path}: not a readable snapshot ({type(err).__name__}: {err}); delete it to '
               'run the condition from its first episode')
        raise SnapshotError(msg) from None
    if not isinstance(payload, dict) or payload.get('format') != FORMAT:
        got = payload.get('format') if isinstance(payload, dict) else type(payload).__name__
        msg = f'{path}: snapshot format {got!r}, expected {FORMAT}; delete it to start again'
        raise SnapshotError(msg)
    differ, details = checkpoints.mismatch(payload.get('fingerprint', {}), fingerprint)
    if differ:
        msg = (f'{path} was made with other settings ({details}); delete it, or use '
               'another --out, to start the condition again')
        raise SnapshotError(msg)
    if not isinstance(payload.get('train'), TrainState):
        msg = f'{path}: the snapshot holds no training state'
        raise SnapshotError(msg)
    print(f'idrrl-experiment: {path.name}: resuming after '
          f'{payload["train"].finished_episodes} episodes of the current block '
          f'({payload["seconds"] / 60:.1f} min of learning so far)', file=sys.stderr, flush=True)
    return payload
