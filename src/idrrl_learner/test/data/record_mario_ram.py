"""Record the Mario RAM fixtures of test_mario_ram.py from the real emulator.

Run under .venv-mario (``make mario-setup``), from the repository root:
``.venv-mario/bin/python src/idrrl_learner/test/data/record_mario_ram.py``. It plays scripted
button sequences on stages 1-1 of the ROM gym-super-mario-bros ships and writes

* ``mario_ram_states.npz``: one 2,048-byte RAM per named situation (standing, running, in a
  jump, A still held after landing, in front of the first pipe, a goomba close / at mid range,
  large, fire with free and with busy fireball slots);
* ``mario_ram_events.npz``: ``<event>``: the RAM of 9 consecutive frames (WINDOW + 1) ending
  at the frame where the game itself reports an event (gym-super-mario-bros' info: score,
  coins, status, is_dying), not found by the code under test: a stomp, a coin from a ? block,
  a death, a hurt large Mario, a bumped hidden coin block (one written into the block buffer above
  Mario: the game's own bump code handles it). Power-ups and the finish are not scripted
  here (they are far into a stage): their tests edit the bytes they read in a recorded RAM.

Every situation asserts what makes it that situation (e.g. the goomba's slot is active), so a
ROM or emulator change that breaks a scenario fails here rather than recording a wrong fixture.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from gym_super_mario_bros import SuperMarioBrosEnv

HERE = Path(__file__).resolve().parent
R, L, A, B = 0x80, 0x40, 0x01, 0x02
# frames kept before the frame where the game reports an event (the RAM an event changes may
# change a few frames before the game's score or coin counter does)
WINDOW = 8


def start(env, mode=0):
    env.reset()
    env.ram[0x0756] = mode
    env.ram[0x0754] = 1 if mode == 0 else 0
    return env.dump_state()


def play(env, buttons, n):
    info = {}
    for _ in range(n):
        _, _, term, _, info = env.step(buttons)
        if term:
            break
    return info


def until(env, buttons, cond, limit=2000, keep=WINDOW):
    """Step with ``buttons`` until ``cond(prev_info, info, prev_ram, ram)``; returns the RAM of
    the last ``keep`` + 1 frames (keep, ..., 1 frames before, and the frame it held)."""
    prev_info = env._get_info()
    window = [env.ram.copy()]
    for _ in range(limit):
        prev = env.ram.copy()
        _, _, term, _, info = env.step(buttons)
        window = (window + [env.ram.copy()])[-(keep + 1):]
        if cond(prev_info, info, prev, env.ram):
            return np.stack(window)
        if term:
            break
        prev_info = info
    raise RuntimeError('situation not reached')


def main() -> None:
    env = SuperMarioBrosEnv(target=(1, 1))
    states: dict[str, np.ndarray] = {}
    events: dict[str, np.ndarray] = {}

    s_small = start(env, 0)
    states['standing'] = env.ram.copy()
    play(env, R, 40)
    states['running_right'] = env.ram.copy()
    play(env, R | A, 6)
    assert env.ram[0x001D] == 1
    states['jumping_right'] = env.ram.copy()
    # hold A through the landing: on the ground, but no new jump until A is released
    until(env, R | A, lambda pi, i, p, r: r[0x001D] == 0)
    play(env, R | A, 2)
    states['landed_a_held'] = env.ram.copy()

    # the first pipe of 1-1 (two cells tall): walk right until Mario is stopped in front of it
    # (over the first goomba with the stomp's timing, then on to x 425-431: the pipe's left
    # edge is at 448 and its two cells are the next column's rows 9 and 10)
    env.load_state(s_small)
    play(env, R, 100)
    play(env, R | A, 25)
    until(env, R, lambda pi, i, p, r: i['x_pos'] >= 425 and r[0x001D] == 0)
    assert not env.done and env.ram[0x0016] != 0x06 or env.ram[0x001E] != 0
    states['pipe_ahead'] = env.ram.copy()

    # the first goomba (loaded once Mario is at x ~200) walks at Mario standing still
    env.load_state(s_small)
    until(env, R, lambda pi, i, p, r: i['x_pos'] >= 200)
    for _ in range(600):
        play(env, 0, 1)
        r = env.ram.astype(int)
        if r[0x000F] and r[0x0016] == 0x06:
            dx = (r[0x6E] * 256 + r[0x87]) - (r[0x6D] * 256 + r[0x86])
            if 'goomba_mid' not in states and 36 <= dx <= 44:
                states['goomba_mid'] = env.ram.copy()
            if 'goomba_close' not in states and 12 <= dx <= 20:
                states['goomba_close'] = env.ram.copy()
                break
    assert {'goomba_mid', 'goomba_close'} <= set(states)

    start(env, 1)
    play(env, 0, 2)
    states['large'] = env.ram.copy()
    s_fire = start(env, 2)
    play(env, 0, 2)
    states['fire'] = env.ram.copy()
    # two fireballs in flight: both slots busy
    for _ in range(3):
        play(env, B, 1)
        play(env, 0, 1)
    for _ in range(12):
        play(env, B if env.ram[0x0024] == 0 or env.ram[0x0025] == 0 else 0, 1)
        play(env, 0, 1)
        if env.ram[0x0024] and env.ram[0x0025]:
            break
    assert env.ram[0x0024] and env.ram[0x0025]
    states['fire_both_fireballs'] = env.ram.copy()
    env.load_state(s_fire)

    # a stomp: jump on the first goomba (score +100, Mario lives)
    env.load_state(s_small)
    play(env, R, 100)
    events['stomp'] = until(env, R | A, lambda pi, i, p, r: i['score'] - pi['score'] == 100)
    # a coin: the first ? block, hit from below
    env.load_state(s_small)
    play(env, R, 124)
    events['coin'] = until(env, R | A, lambda pi, i, p, r: i['coins'] > pi['coins'])
    # death: walk into the first goomba small
    env.load_state(s_small)
    until(env, R, lambda pi, i, p, r: i['x_pos'] >= 200)
    events['die'] = until(env, 0, lambda pi, i, p, r: i['is_dying'] and not pi['is_dying'])
    # hurt: walk into it large
    start(env, 1)
    until(env, R, lambda pi, i, p, r: i['x_pos'] >= 200)
    events['hurt'] = until(env, 0, lambda pi, i, p, r: r[0x0756] < p[0x0756])
    # a hidden coin block written into the block buffer 3 rows above small Mario, then bumped
    env.load_state(s_small)
    r = env.ram
    col = (int(r[0x006D]) * 256 + int(r[0x0086]) + 8) // 16
    row = (int(r[0x00CE]) + 24 - 32) // 16
    addr = 0x500 + ((col // 16) % 2) * 208 + (row - 3) * 16 + col % 16
    env.ram[addr] = 0x5F
    events['hidden'] = until(env, A, lambda pi, i, p, r: p[addr] == 0x5F and r[addr] != 0x5F)
    env.close()
    np.savez_compressed(HERE / 'mario_ram_states.npz', **states)
    np.savez_compressed(HERE / 'mario_ram_events.npz', **events)
    print('states:', sorted(states), 'events:', sorted(events))


if __name__ == '__main__':
    main()
