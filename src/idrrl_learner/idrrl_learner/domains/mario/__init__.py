"""Super Mario Bros. on the NES as the thesis's Mario benchmark (Sec 3.2, Sec 4.1.1.1).

* :mod:`.ram`: the state, the 12 super actions and the rewards as pure functions of the 2 KB
  RAM (numpy only; the RAM address table is its docstring and docs/mario.md);
* :mod:`.worker`: one emulator in a process of its own under ``.venv-mario`` (Python 3.13);
* :mod:`.env`: :class:`MarioVectorEnv` / :class:`MarioEnv`, the domain ``'mario'`` on N workers.

Importing this package starts nothing; the workers start when an env is built.
"""

from __future__ import annotations

from idrrl_learner.domains.mario.env import (
    ALL_STAGES,
    DEFAULT_MODES,
    DEFAULT_STAGES,
    MarioEnv,
    MarioVectorEnv,
    emulator_missing,
    find_worker_python,
    mario_spec,
)
from idrrl_learner.domains.mario.errors import MarioError, MarioSetupError, MarioWorkerError

__all__ = [
    'ALL_STAGES',
    'DEFAULT_MODES',
    'DEFAULT_STAGES',
    'MarioEnv',
    'MarioError',
    'MarioSetupError',
    'MarioVectorEnv',
    'MarioWorkerError',
    'emulator_missing',
    'find_worker_python',
    'mario_spec',
]
