"""The Mario domain (thesis Sec 3.2) on a vector of NES emulator workers.

Each copy is one :mod:`~idrrl_learner.domains.mario.worker` process running Super Mario Bros. in
nes-py under ``.venv-mario``'s Python 3.13 (``make mario-setup``); this side (the learner's
Python) only sends actions and reads answers over the workers' pipes, all workers at once, so
N workers step in parallel on N cores.

Observation: the 10 features of :mod:`~idrrl_learner.domains.mario.ram` (can jump, on ground,
can shoot, direction 0-8, mode, enemies close and at mid range in 8 directions, obstacles in the
4 cells ahead, the closest enemy's cell x and y in the 21 x 21 cells around Mario), as float64.

Actions: the thesis's 12 super actions (left / right / none x jump x run-fire), held for
``frame_skip`` emulator frames (default 2: 30 decisions per second, near the Mario AI
benchmark's 24).

Reward: the thesis's (kill 10, mushroom 58, fire flower 64, coin 16, hidden block 24,
finish 1024, hurt -42, die -512), summed over the step's frames. ``spec.r_max`` is 1024.

Start (per episode, drawn from the env's generator): a stage uniformly from ``stages``
(default the 4 stages of world 1; any of the 32 ``(world, stage)`` of the ROM may be listed)
and a start mode uniformly from ``modes`` (default small, large and fire), written into RAM.
The thesis's procedurally generated levels (Infinite Mario, a seed in [0, 10^6]) have no
counterpart: the NES levels are the ROM's 32.

Episode end: termination when Mario dies (an enemy, a pit, the level timer) or finishes the
stage (flagpole, or the axe of a castle); truncation after ``max_episode_steps`` steps
(default 5,000 steps of 2 frames: longer than the level timer of 400 game seconds, 9,600
frames). A finish on the last step is termination only.

Besides the protocol: :attr:`last_events` (the 8 event counts of each copy's last step),
:attr:`x_pos`, :attr:`stage`, :attr:`start_mode`; with ``record_ram=True`` :attr:`last_ram` (the
2,048 RAM bytes after each copy's last step or reset) and with ``frames=True``
:attr:`last_frames` (each copy's screen downscaled by ``frame_stride``, RGB uint8).

A worker that dies, breaks its pipe, does not answer within ``timeout_s`` or raises in the
emulator raises :class:`~idrrl_learner.domains.mario.errors.MarioWorkerError` (naming the
worker, its exit code and its stderr's end) and closes every worker. Workers end on
:meth:`MarioVectorEnv.close`, on leaving ``with``, when the env is collected, and at exit.
"""

from __future__ import annotations

import json
import os
import select
import subprocess
import tempfile
import time
import weakref
from collections.abc import Sequence
from pathlib import Path
from typing import IO, Any

import numpy as np

from idrrl_common.validation import check_int
from idrrl_learner.domains.base import (
    DomainSpec,
    check_actions,
    check_can_step,
    check_reset_mask,
)
from idrrl_learner.domains.mario import ram as mario_ram
from idrrl_learner.domains.mario import worker as proto
from idrrl_learner.domains.mario.errors import MarioSetupError, MarioWorkerError
from idrrl_learner.errors import ConfigError, IdrrlError

WORKER = Path(__file__).resolve().with_name('worker.py')
ALL_STAGES = tuple((w, s) for w in range(1, 9) for s in range(1, 5))
DEFAULT_STAGES = ((1, 1), (1, 2), (1, 3), (1, 4))
DEFAULT_MODES = (mario_ram.SMALL, mario_ram.LARGE, mario_ram.FIRE)
VENV_DIR = '.venv-mario'
PYTHON_ENV = 'IDRRL_MARIO_PYTHON'
_STDERR_TAIL = 2000


def find_worker_python() -> Path:
    """The interpreter of ``.venv-mario``: ``$IDRRL_MARIO_PYTHON``, else ``.venv-mario/bin/python``
    in the first of this file's parent directories, or the working directory and its parents,
    that has one. MarioSetupError (saying how to make it) when there is none."""
    explicit = os.environ.get(PYTHON_ENV)
    if explicit:
        path = Path(explicit)
        if not os.access(path, os.X_OK):
            msg = f'{PYTHON_ENV}={explicit!r} is not an executable file'
            raise MarioSetupError(msg)
        return path
    roots = [*Path(__file__).resolve().parents, Path.cwd(), *Path.cwd().resolve().parents]
    for root in roots:
        candidate = root / VENV_DIR / 'bin' / 'python'
        if os.access(candidate, os.X_OK):
            return candidate
    msg = (f'the Mario domain needs {VENV_DIR}/ (Python 3.13 with nes-py 9.0.1 and '
           f'gym-super-mario-bros 9.1.0), found in none of {len(roots)} directories from '
           f'{roots[0]} and {Path.cwd()} up: run `make mario-setup` in the repository (it needs '
           'a Python 3.13: $MARIO_PYTHON, python3.13 on PATH, or pyenv 3.13.0), or set '
           f'{PYTHON_ENV} to such an interpreter')
    raise MarioSetupError(msg)


def emulator_missing() -> str | None:
    """None when the Mario emulator can run here, else what is missing, said so that a
    skipped test or benchmark can print it: no ``.venv-mario`` (:func:`find_worker_python`'s
    message), or an interpreter that cannot import nes-py and gym-super-mario-bros (with the
    last line of its error)."""
    try:
        python = find_worker_python()
    except MarioSetupError as err:
        return str(err)
    probe = subprocess.run([str(python), '-I', '-c', 'import nes_py, gym_super_mario_bros'],
                           capture_output=True, text=True, timeout=120)
    if probe.returncode:
        lines = probe.stderr.strip().splitlines()
        return (f'{python} cannot import the emulator ({lines[-1] if lines else "no error"});'
                ' run `make mario-setup`')
    return None


def mario_spec(max_episode_steps: int = 5000) -> DomainSpec:
    low, high = mario_ram.FEATURE_LOW.copy(), mario_ram.FEATURE_HIGH.copy()
    low.flags.writeable = False
    high.flags.writeable = False
    return DomainSpec(name='mario', state_low=low, state_high=high,
                      state_names=mario_ram.FEATURE_NAMES, n_actions=mario_ram.N_ACTIONS,
                      action_names=mario_ram.ACTION_NAMES,
                      max_episode_steps=check_int('max_episode_steps', max_episode_steps, 1),
                      r_max=max(mario_ram.EVENT_REWARDS))


def _check_stages(stages: Sequence[tuple[int, int]]) -> tuple[tuple[int, int], ...]:
    out = tuple((int(w), int(s)) for w, s in stages)
    bad = [ws for ws in out if ws not in ALL_STAGES]
    if not out or bad:
        msg = f'stages must be a non-empty list of (world 1-8, stage 1-4), got {list(stages)!r}'
        raise ConfigError(msg)
    return out


def _check_modes(modes: Sequence[int]) -> tuple[int, ...]:
    out = tuple(int(m) for m in modes)
    if not out or any(m not in DEFAULT_MODES for m in out):
        msg = f'modes must be a non-empty list of 0 (small), 1 (large), 2 (fire), got {modes!r}'
        raise ConfigError(msg)
    return out


class _Worker:
    """One worker process and its pipes."""

    def __init__(self, index: int, python: Path, frame_skip: int, frame_stride: int) -> None:
        self.index = index
        self.stderr = tempfile.TemporaryFile()
        try:
            self.proc = subprocess.Popen(
                # -I: the learner's PYTHONPATH (its 3.11 site-packages, the colcon overlay)
                # must not reach the 3.13 interpreter; the worker loads ram.py by path.
                [str(python), '-I', '-u', str(WORKER), '--frame-skip', str(frame_skip),
                 '--frame-stride', str(frame_stride)],
                stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=self.stderr, bufsize=0,
                start_new_session=True)
        except OSError as err:
            self.stderr.close()
            msg = f'cannot start Mario worker {index} with {python}: {err}'
            raise MarioSetupError(msg) from err
        assert self.proc.stdin is not None and self.proc.stdout is not None
        self.stdin: IO[bytes] = self.proc.stdin
        self.fd = self.proc.stdout.fileno()

    def describe(self, what: str) -> str:
        try:
            code = self.proc.wait(timeout=1.0)
        except subprocess.TimeoutExpired:
            code = None
        self.stderr.seek(0, os.SEEK_END)
        size = self.stderr.tell()
        self.stderr.seek(max(0, size - _STDERR_TAIL))
        tail = self.stderr.read().decode(errors='replace').strip()
        state = 'still running' if code is None else f'exit code {code}'
        return (f'Mario worker {self.index} (pid {self.proc.pid}) {what} ({state}); '
                f'its stderr ends: {tail or "(empty)"}')

    def send(self, data: bytes) -> None:
        try:
            self.stdin.write(data)
            self.stdin.flush()
        except (BrokenPipeError, OSError) as err:
            msg = self.describe(f'broke its pipe ({type(err).__name__})')
            raise MarioWorkerError(msg) from err

    def read(self, n: int, deadline: float) -> bytes:
        chunks = []
        while n:
            left = deadline - time.monotonic()
            ready, _, _ = select.select([self.fd], [], [], max(0.0, left))
            if not ready:
                msg = self.describe('did not answer in time')
                raise MarioWorkerError(msg)
            chunk = os.read(self.fd, n)
            if not chunk:
                msg = self.describe('closed its pipe: the emulator process died')
                raise MarioWorkerError(msg)
            chunks.append(chunk)
            n -= len(chunk)
        return b''.join(chunks)

    def read_text(self, deadline: float) -> tuple[int, str]:
        (status,) = proto.STATUS.unpack(self.read(proto.STATUS.size, deadline))
        return status, self.read_text_body(deadline)

    def read_text_body(self, deadline: float) -> str:
        (length,) = proto.TEXT_LENGTH.unpack(self.read(proto.TEXT_LENGTH.size, deadline))
        return self.read(length, deadline).decode(errors='replace')


def _shutdown(workers: list[_Worker]) -> None:
    """Ask each worker to exit, then terminate and reap what is left (no zombies)."""
    for w in workers:
        if w.proc.poll() is None:
            try:
                w.stdin.write(proto.REQUEST.pack(proto.CLOSE, 0, 0, 0, 0))
                w.stdin.flush()
            except OSError:
                pass
        try:
            w.stdin.close()
        except OSError:
            pass
    deadline = time.monotonic() + 3.0
    for w in workers:
        try:
            w.proc.wait(timeout=max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            w.proc.terminate()
            try:
                w.proc.wait(timeout=2.0)
            except subprocess.TimeoutExpired:
                w.proc.kill()
                w.proc.wait()
        if w.proc.stdout is not None:
            w.proc.stdout.close()
        w.stderr.close()
    workers.clear()


class MarioVectorEnv:
    """``num_envs`` Mario emulators, one worker process each (the VectorEnv protocol)."""

    def __init__(self, num_envs: int, *, stages: Sequence[tuple[int, int]] = DEFAULT_STAGES,
                 modes: Sequence[int] = DEFAULT_MODES, frame_skip: int = 2,
                 max_episode_steps: int = 5000, frames: bool = False, frame_stride: int = 4,
                 record_ram: bool = False, python: str | os.PathLike[str] | None = None,
                 timeout_s: float = 60.0, rng: np.random.Generator | None = None) -> None:
        self.num_envs = check_int('num_envs', num_envs, 1)
        self.stages = _check_stages(stages)
        self.modes = _check_modes(modes)
        self.frame_skip = check_int('frame_skip', frame_skip, 1)
        self.frame_stride = check_int('frame_stride', frame_stride, 1)
        self.spec = mario_spec(max_episode_steps)
        self.max_episode_steps = self.spec.max_episode_steps
        self.frames = bool(frames)
        self.record_ram = bool(record_ram)
        self.timeout_s = float(timeout_s)
        self._flags = (proto.WANT_RAM if self.record_ram else 0) | (
            proto.WANT_FRAME if self.frames else 0)
        self._rng = rng
        self._started = False
        self._obs = np.zeros((self.num_envs, mario_ram.N_FEATURES))
        self._steps = np.zeros(self.num_envs, dtype=np.int64)
        self._done = np.zeros(self.num_envs, dtype=bool)
        self._reward = np.zeros(self.num_envs)
        self._term = np.zeros(self.num_envs, dtype=bool)
        self.last_events = np.zeros((self.num_envs, len(mario_ram.EVENT_NAMES)), dtype=np.int64)
        self.x_pos = np.zeros(self.num_envs, dtype=np.int64)
        self.stage = [(0, 0)] * self.num_envs
        self.start_mode = np.zeros(self.num_envs, dtype=np.int64)
        self.last_ram = np.zeros((self.num_envs, mario_ram.RAM_SIZE), dtype=np.uint8)
        self.last_frames: list[np.ndarray | None] = [None] * self.num_envs
        self.hello: list[dict[str, Any]] = []
        exe = Path(python) if python is not None else find_worker_python()
        self._workers: list[_Worker] = []
        # Registered before the first worker starts: a failure below still reaps them all.
        self._finalizer = weakref.finalize(self, _shutdown, self._workers)
        try:
            for i in range(self.num_envs):
                self._workers.append(_Worker(i, exe, self.frame_skip, self.frame_stride))
            deadline = time.monotonic() + self.timeout_s
            for w in self._workers:
                status, text = w.read_text(deadline)
                if status != proto.OK:
                    msg = (f'Mario worker {w.index} under {exe} cannot run the emulator: {text}; '
                           'run `make mario-setup` (it installs requirements-mario.txt)')
                    raise MarioSetupError(msg)
                self.hello.append(json.loads(text))
        except BaseException:
            self.close()
            raise

    # --- lifecycle --------------------------------------------------------------------------
    def close(self) -> None:
        """End every worker (idempotent)."""
        self._finalizer()

    @property
    def closed(self) -> bool:
        return not self._finalizer.alive

    def __enter__(self) -> MarioVectorEnv:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def pids(self) -> list[int]:
        return [w.proc.pid for w in self._workers]

    @property
    def elapsed_steps(self) -> np.ndarray:
        return self._steps.copy()

    @property
    def ended(self) -> np.ndarray:
        return self._done.copy()

    # --- exchange ----------------------------------------------------------------------------
    def _exchange(self, requests: dict[int, bytes]) -> None:
        """Send each listed worker its request, then read every answer into the buffers."""
        if self.closed:
            msg = 'MarioVectorEnv is closed'
            raise IdrrlError(msg)
        try:
            for i, req in requests.items():
                self._workers[i].send(req)
            deadline = time.monotonic() + self.timeout_s
            for i in requests:
                self._receive(i, deadline)
        except MarioWorkerError:
            self.close()  # one broken worker breaks the batch: end them all, leave no zombie
            raise

    def _receive(self, i: int, deadline: float) -> None:
        w = self._workers[i]
        (status,) = proto.STATUS.unpack(w.read(proto.STATUS.size, deadline))
        if status != proto.OK:
            text = w.read_text_body(deadline)
            msg = w.describe(f'failed in the emulator: {text.strip().splitlines()[-1]}')
            raise MarioWorkerError(msg)
        fields = proto.REPLY.unpack(w.read(proto.REPLY.size, deadline))
        nf, ne = proto.N_FEATURES, proto.N_EVENTS
        self._obs[i] = fields[:nf]
        self._reward[i] = fields[nf]
        self._term[i] = bool(fields[nf + 1])
        self.last_events[i] = fields[nf + 2:nf + 2 + ne]
        x, world, stage, _status, _frames, n_ram, h, wd = fields[nf + 2 + ne:]
        self.x_pos[i] = x
        self.stage[i] = (world, stage)
        if n_ram:
            self.last_ram[i] = np.frombuffer(w.read(n_ram, deadline), dtype=np.uint8)
        if h and wd:
            data = w.read(h * wd * 3, deadline)
            self.last_frames[i] = np.frombuffer(data, dtype=np.uint8).reshape(h, wd, 3)

    def _reset_requests(self, idx: np.ndarray) -> dict[int, bytes]:
        assert self._rng is not None  # set by reset before any call
        out = {}
        for i in idx.tolist():
            world, stage = self.stages[int(self._rng.integers(len(self.stages)))]
            mode = self.modes[int(self._rng.integers(len(self.modes)))]
            self.start_mode[i] = mode
            out[i] = proto.REQUEST.pack(proto.RESET, world, stage, mode, self._flags)
        return out

    def _restart(self, idx: np.ndarray) -> None:
        self._reward = np.zeros(self.num_envs)
        self._term = np.zeros(self.num_envs, dtype=bool)
        self._exchange(self._reset_requests(idx))
        self._steps[idx] = 0
        self._done[idx] = False
        self.last_events[idx] = 0

    def reset(self, *, seed: int | None = None) -> np.ndarray:
        """Start every copy on a random stage in a random mode; returns obs (num_envs, 10)."""
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        elif self._rng is None:
            self._rng = np.random.default_rng()
        self._restart(np.arange(self.num_envs))
        self._started = True
        return self._obs.copy()

    def reset_where(self, mask: np.ndarray) -> np.ndarray:
        """Restart the copies where ``mask`` (bool, (num_envs,)) is True; returns all obs."""
        mask = check_reset_mask('MarioVectorEnv', self._started, mask, self.num_envs)
        if mask.any():
            self._restart(np.flatnonzero(mask))
        return self._obs.copy()

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Step every copy; returns ``(obs, reward, terminated, truncated)``, batch-first."""
        check_can_step('MarioVectorEnv', self._started, self._done)
        acts = check_actions(actions, self.num_envs, mario_ram.N_ACTIONS)
        self._reward = np.zeros(self.num_envs)
        self._term = np.zeros(self.num_envs, dtype=bool)
        self._exchange({i: proto.REQUEST.pack(proto.STEP, int(a), 0, 0, self._flags)
                        for i, a in enumerate(acts.tolist())})
        self._steps += 1
        terminated = self._term.copy()
        # The time limit only truncates copies that did not also end in the game.
        truncated = ~terminated & (self._steps >= self.max_episode_steps)
        self._done = terminated | truncated
        return self._obs.copy(), self._reward.copy(), terminated, truncated


class MarioEnv:
    """One Mario episode at a time, Gymnasium-style: a batch of one of :class:`MarioVectorEnv`."""

    def __init__(self, *, stages: Sequence[tuple[int, int]] = DEFAULT_STAGES,
                 modes: Sequence[int] = DEFAULT_MODES, frame_skip: int = 2,
                 max_episode_steps: int = 5000, frames: bool = False, frame_stride: int = 4,
                 record_ram: bool = False, python: str | os.PathLike[str] | None = None,
                 timeout_s: float = 60.0, rng: np.random.Generator | None = None) -> None:
        # The keywords are MarioVectorEnv's, spelled out: the registry and the Gymnasium
        # wrapper (gymnasium_envs) read the defaults, max_episode_steps, off this signature.
        self._venv = MarioVectorEnv(
            1, stages=stages, modes=modes, frame_skip=frame_skip,
            max_episode_steps=max_episode_steps, frames=frames, frame_stride=frame_stride,
            record_ram=record_ram, python=python, timeout_s=timeout_s, rng=rng)
        self.spec = self._venv.spec
        self.max_episode_steps = self.spec.max_episode_steps
        self._started = False

    def close(self) -> None:
        self._venv.close()

    def __enter__(self) -> MarioEnv:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def vector(self) -> MarioVectorEnv:
        return self._venv

    def _info(self) -> dict[str, Any]:
        v = self._venv
        return {'elapsed_steps': int(v.elapsed_steps[0]), 'x_pos': int(v.x_pos[0]),
                'stage': v.stage[0], 'start_mode': int(v.start_mode[0]),
                'events': mario_ram.MarioEvents(*(int(n) for n in v.last_events[0])),
                # termination is a death or a finish: only the finish is the goal
                'reached_goal': bool(v.last_events[0, mario_ram.EVENT_NAMES.index('finished')])}

    def reset(self, *, seed: int | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        obs = self._venv.reset(seed=seed)
        self._started = True
        return obs[0], self._info()

    def step(self, action: int) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Apply ``action``; ``info`` holds the step's ``events``, ``reached_goal`` (the
        stage finished), ``x_pos``, ``stage`` and ``start_mode``."""
        if not self._started:
            msg = 'MarioEnv.step called before reset(); call reset(seed=...) first'
            raise IdrrlError(msg)
        if (isinstance(action, bool | np.bool_) or not isinstance(action, int | np.integer)
                or not 0 <= action < mario_ram.N_ACTIONS):
            msg = f'action must be an int in 0..{mario_ram.N_ACTIONS - 1}, got {action!r}'
            raise ConfigError(msg)
        if self._venv.ended[0]:
            msg = 'MarioEnv.step called after the episode ended; call reset() first'
            raise IdrrlError(msg)
        obs, r, term, trunc = self._venv.step(np.array([action], dtype=np.int64))
        return obs[0], float(r[0]), bool(term[0]), bool(trunc[0]), self._info()
