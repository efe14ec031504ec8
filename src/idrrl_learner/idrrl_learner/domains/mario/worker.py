"""One Super Mario Bros. emulator in a process of its own, answering over its stdin / stdout.

Run by :class:`~idrrl_learner.domains.mario.env.MarioVectorEnv` as
``.venv-mario/bin/python worker.py --frame-skip K --frame-stride S`` (Python 3.13, with
nes-py 9.0.1 and gym-super-mario-bros 9.1.0: ``make mario-setup``). At import it needs only the
standard library (the learner's Python 3.11 imports this module for the protocol constants);
:func:`main` imports numpy, nes_py and gym_super_mario_bros, and loads the pure
:mod:`~idrrl_learner.domains.mario.ram` next to this file by path (the ``idrrl_learner`` package
is not installed in ``.venv-mario``).

Protocol (little-endian, one request, one answer, in order):

* after start, the worker sends a *text* answer: :data:`OK` and a JSON hello (versions), or
  :data:`FAILED` and the error (e.g. a missing package);
* request :data:`REQUEST` = ``(command, a, b, c, flags)``:

  - :data:`RESET` ``(world, stage, mode)``: restore the stage's start, write the start mode;
  - :data:`STEP` ``(action, 0, 0)``: hold super action ``action`` for ``frame_skip`` frames
    (fewer if the episode ends);
  - :data:`CLOSE`: close the emulators and exit 0 (no answer).

  ``flags``: :data:`WANT_RAM` appends the 2,048 RAM bytes, :data:`WANT_FRAME` the screen
  downscaled by ``frame_stride`` (every S-th row and column, RGB uint8).
* answer to RESET / STEP: :data:`OK` + :data:`REPLY` (features 10 x int16, thesis reward f64,
  terminated u8, the 8 event counts u8, x position u16, world, stage, status u8, frames
  advanced u16, RAM bytes u16, frame height u16, width u16) + RAM + frame; or :data:`FAILED` +
  u32 length + UTF-8 text (the emulator raised), after which the worker exits 1.

stdout carries only the protocol: the worker moves file descriptor 1 to stderr before
importing the emulator, so a library's print cannot corrupt it.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import json
import os
import struct
import sys
import traceback
from pathlib import Path
from typing import Any, BinaryIO

OK, FAILED = 0, 1
RESET, STEP, CLOSE = 1, 2, 3
WANT_RAM, WANT_FRAME = 1, 2
REQUEST = struct.Struct('<5B')
N_FEATURES = 10
N_EVENTS = 8
REPLY = struct.Struct(f'<{N_FEATURES}hdB{N_EVENTS}BH3BHHHH')
TEXT_LENGTH = struct.Struct('<I')
STATUS = struct.Struct('<B')
RAM_SIZE = 2048


def read_exact(stream: BinaryIO, n: int) -> bytes:
    """``n`` bytes from ``stream``; EOFError if it ends first."""
    chunks = []
    while n:
        chunk = stream.read(n)
        if not chunk:
            msg = f'stream ended with {n} bytes missing'
            raise EOFError(msg)
        chunks.append(chunk)
        n -= len(chunk)
    return b''.join(chunks)


def write_text(out: BinaryIO, status: int, text: str) -> None:
    data = text.encode()
    out.write(STATUS.pack(status) + TEXT_LENGTH.pack(len(data)) + data)
    out.flush()


def _load_ram_module() -> Any:
    path = Path(__file__).with_name('ram.py')
    spec = importlib.util.spec_from_file_location('_idrrl_mario_ram', path)
    if spec is None or spec.loader is None:
        msg = f'cannot load {path}'
        raise ImportError(msg)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


class _Emulators:
    """One SuperMarioBrosEnv per stage, built when first asked for (about 0.5 s each)."""

    def __init__(self, frame_skip: int, frame_stride: int) -> None:
        import numpy as np

        # Only .venv-mario has the emulator: imported by name, so that the learner's mypy (which
        # checks this module without it) has nothing to resolve.
        self.gsmb = importlib.import_module('gym_super_mario_bros')
        self.np = np
        self.mario = _load_ram_module()
        self.frame_skip = frame_skip
        self.frame_stride = frame_stride
        self.envs: dict[tuple[int, int], Any] = {}
        self.env: Any = None
        self.done = True

    def close(self) -> None:
        for env in self.envs.values():
            env.close()
        self.envs.clear()

    def _env(self, world: int, stage: int) -> Any:
        key = (world, stage)
        if key not in self.envs:
            self.envs[key] = self.gsmb.SuperMarioBrosEnv(target=key)
        return self.envs[key]

    def reset(self, world: int, stage: int, mode: int) -> tuple[Any, float, bool, Any, int]:
        self.env = self._env(world, stage)
        self.env.reset()
        self.mario.set_start_mode(self.env.ram, mode)
        self.done = False
        return self.mario.features(self.env.ram), 0.0, False, self.mario.MarioEvents(), 0

    def step(self, action: int) -> tuple[Any, float, bool, Any, int]:
        if self.env is None or self.done:
            msg = 'step before reset, or after the episode ended'
            raise RuntimeError(msg)
        if not 0 <= action < self.mario.N_ACTIONS:
            msg = f'action must be in 0..{self.mario.N_ACTIONS - 1}, got {action}'
            raise RuntimeError(msg)
        buttons = self.mario.ACTION_BUTTONS[action]
        total = self.mario.MarioEvents()
        ram = self.env.ram  # a live view of the emulator's RAM
        prev = ram.tolist()  # the pure functions read lists fastest
        frames = 0
        terminated = False
        for _ in range(self.frame_skip):
            _, _, terminated, truncated, _ = self.env.step(buttons)
            frames += 1
            now = ram.tolist()
            total = self.mario.add_events(total, self.mario.events(prev, now))
            prev = now
            if terminated or truncated:
                break
        self.done = bool(terminated)
        return self.mario.features(prev), self.mario.reward(total), self.done, total, frames

    def answer(self, out: BinaryIO, result: tuple[Any, float, bool, Any, int],
               flags: int) -> None:
        np = self.np
        feats, reward, terminated, ev, frames = result
        ram = self.env.ram
        x = int(ram[0x006D]) * 256 + int(ram[0x0086])
        world, stage = self.mario.stage_of(ram)
        parts = [b'']
        h = w = 0
        if flags & WANT_RAM:
            parts.append(bytes(np.asarray(ram, dtype=np.uint8)))
        if flags & WANT_FRAME:
            frame = np.ascontiguousarray(
                self.env.screen[::self.frame_stride, ::self.frame_stride], dtype=np.uint8)
            h, w = frame.shape[:2]
            parts.append(frame.tobytes())
        head = REPLY.pack(*(int(v) for v in feats), reward, int(terminated),
                          *(min(int(n), 255) for n in ev), x, world, stage,
                          int(ram[0x0756]), frames, RAM_SIZE if flags & WANT_RAM else 0, h, w)
        out.write(STATUS.pack(OK) + head + b''.join(parts))
        out.flush()


def serve(inp: BinaryIO, out: BinaryIO, frame_skip: int, frame_stride: int) -> int:
    try:
        emus = _Emulators(frame_skip, frame_stride)
        from importlib.metadata import version

        hello = {'python': sys.version.split()[0], 'pid': os.getpid(),
                 'nes_py': version('nes_py'),
                 'gym_super_mario_bros': version('gym_super_mario_bros')}
    except BaseException as err:  # reported to the client, which names it
        write_text(out, FAILED, f'{type(err).__name__}: {err}')
        return 1
    write_text(out, OK, json.dumps(hello))
    try:
        while True:
            try:
                command, a, b, c, flags = REQUEST.unpack(read_exact(inp, REQUEST.size))
            except EOFError:
                return 0  # the client went away: nothing to answer
            if command == CLOSE:
                return 0
            if command == RESET:
                emus.answer(out, emus.reset(a, b, c), flags)
            elif command == STEP:
                emus.answer(out, emus.step(a), flags)
            else:
                msg = f'unknown command {command}'
                raise RuntimeError(msg)
    except BrokenPipeError:
        return 1
    except BaseException:
        write_text(out, FAILED, traceback.format_exc())
        return 1
    finally:
        emus.close()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument('--frame-skip', type=int, default=2)
    p.add_argument('--frame-stride', type=int, default=4)
    args = p.parse_args(argv)
    # The protocol owns the original stdout; fd 1 becomes stderr for anything else.
    out = os.fdopen(os.dup(1), 'wb')
    os.dup2(2, 1)
    inp = os.fdopen(os.dup(0), 'rb', buffering=0)
    return serve(inp, out, max(1, args.frame_skip), max(1, args.frame_stride))


if __name__ == '__main__':
    sys.exit(main())
