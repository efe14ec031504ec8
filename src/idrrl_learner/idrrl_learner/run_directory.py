"""A learner's run directory, ``<runs_root>/<run_id>/``: where each of its files lives and
which per-episode checkpoints it keeps (``keep_checkpoints``).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from idrrl_interfaces.run_ids import check_run_id
from idrrl_learner.errors import ConfigError

KEEP_LAST = 'last'
KEEP_ALL = 'all'
CHECKPOINT_DIGITS = 5


def keep_limit(keep_checkpoints: str) -> int | None:
    """How many per-episode checkpoints a ``keep_checkpoints`` value keeps: None = all.

    ``'last'`` -> 0 (only ``checkpoint.npz``), ``'all'`` -> None, ``'N'`` (N >= 1) -> N.
    """
    if keep_checkpoints == KEEP_LAST:
        return 0
    if keep_checkpoints == KEEP_ALL:
        return None
    text = keep_checkpoints if isinstance(keep_checkpoints, str) else ''
    if text.isascii() and text.isdigit() and int(text) >= 1:
        return int(text)
    msg = (f'keep_checkpoints = {keep_checkpoints!r} is invalid: expected {KEEP_LAST!r}, '
           f'{KEEP_ALL!r} or a number N >= 1 (as a string) of newest checkpoints to keep')
    raise ConfigError(msg)


@dataclass(frozen=True)
class RunDirectory:
    """The files of one run: ``<runs_root>/<run_id>/``.

    ``keep_checkpoints`` says which per-episode checkpoints ``checkpoints/<k>.npz`` the run
    keeps besides ``checkpoint.npz`` (see the module docstring): ``'last'`` (none), ``'all'``
    or ``'N'``. It is a storage choice, not part of what is learned: it is not saved with the
    run, and a resumed run may change it.
    """

    path: Path
    keep_checkpoints: str = KEEP_LAST

    def __post_init__(self) -> None:
        keep_limit(self.keep_checkpoints)

    @classmethod
    def of(cls, runs_root: str | os.PathLike[str], run_id: str, *,
           keep_checkpoints: str = KEEP_LAST) -> RunDirectory:
        check_run_id(run_id, ConfigError)
        return cls(Path(runs_root).expanduser() / run_id, keep_checkpoints)

    @property
    def run_id(self) -> str:
        return self.path.name

    @property
    def checkpoint(self) -> Path:
        return self.path / 'checkpoint.npz'

    @property
    def staged_checkpoint(self) -> Path:
        return self.path / '.checkpoint.staged.npz'

    @property
    def sidecar(self) -> Path:
        return self.path / 'learner.json'

    @property
    def episodes_csv(self) -> Path:
        return self.path / 'episodes.csv'

    @property
    def demonstrations(self) -> Path:
        return self.path / 'demonstrations.npz'

    @property
    def checkpoints_dir(self) -> Path:
        return self.path / 'checkpoints'

    def episode_checkpoint(self, episode: int) -> Path:
        """``checkpoints/<episode>.npz``: the checkpoint taken before ``episode`` (0-based)."""
        return self.checkpoints_dir / f'{episode:0{CHECKPOINT_DIGITS}d}.npz'

    def kept_checkpoints(self) -> dict[int, Path]:
        """The per-episode checkpoints on disk: episode -> path, in episode order."""
        if not self.checkpoints_dir.is_dir():
            return {}
        found = {int(p.stem): p for p in self.checkpoints_dir.glob('*.npz')
                 if p.stem.isascii() and p.stem.isdigit()}
        return dict(sorted(found.items()))
