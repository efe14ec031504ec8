r"""The Mario state, super actions and rewards of thesis Sec 3.2, read off the NES's 2 KB RAM.

Pure numpy and the standard library, nothing else: the emulator worker
(:mod:`~idrrl_learner.domains.mario.worker`, under ``.venv-mario``'s Python 3.13) loads this file
by path and the learner's side (Python 3.11) imports it as a module, so both compute the same
thing from the same bytes, and the tests run it on recorded RAM snapshots without an emulator.

RAM addresses used (Super Mario Bros., NTSC; names as in the community disassembly)::

    =============  ======================  =================================================
    Address        Name                    Use here
    =============  ======================  =================================================
    0x000D         PreviousA_B_Buttons     bit 7 = A held last frame: a new jump needs A
                                           released first (``can_jump``)
    0x000E         GameEngineSubroutine    0x0B dying, 0x06 dead (``died``)
    0x000F-0x0013  Enemy_Flag (slots 0-4)  non-zero: the slot holds an object
    0x0016-0x001A  Enemy_ID                object kind: hazards (:data:`HAZARD_IDS`) are
                                           enemies; 0x2D Bowser / 0x31 flagpole flag (finish)
    0x001D         Player_State            0 on ground, 1 jumping, 2 falling, 3 flagpole
                                           (``on_ground``, ``can_jump``, ``finished``)
    0x001E-0x0022  Enemy_State             bit 5 (0x20) defeated (fireball, shell, bumped),
                                           bit 2 (0x04) stomped (``kills``)
    0x0024-0x0025  Fireball_State          0 = the fireball slot is free (``can_shoot``)
    0x0033         Player_FacingDir        1 right, 2 left (the column ``obstacles`` reads)
    0x0057         Player_X_Speed          signed, + right (``direction``)
    0x006D         Player_PageLoc          Mario's x = 256 * page + x
    0x006E-0x0072  Enemy_PageLoc           enemies' x = 256 * page + x
    0x0086         Player_X_Position
    0x0087-0x008B  Enemy_X_Position
    0x009F         Player_Y_Speed          signed, + down (``direction``)
    0x00B5         Player_Y_HighPos        1 = on screen; > 1 fallen into a pit (``died``)
    0x00B6-0x00BA  Enemy_Y_HighPos         enemies off screen vertically (!= 1) are ignored
    0x00CE         Player_Y_Position       top of Mario's 32-px box (bottom = y + 32)
    0x00CF-0x00D3  Enemy_Y_Position        8 px above a 16-px enemy's top (bottom = y + 24)
    0x0500-0x069F  block buffer            2 pages x 13 rows x 16 columns of metatiles; the
                                           row of screen y is (y - 32) // 16 (``obstacles``,
                                           ``hidden_blocks``)
    0x0754         PlayerSize              0 big, 1 small (written with the start mode)
    0x0756         PlayerStatus            0 small, 1 big, 2 fire (``mode``, ``can_shoot``,
                                           ``mushrooms``, ``flowers``, ``hurt``)
    0x075C         LevelNumber             stage - 1
    0x075E         CoinTally               coins, binary, wraps at 100 (``coins``)
    0x075F         WorldNumber             world - 1
    0x0770         OperMode                2 = end of world (the axe; ``finished``)
    =============  ======================  =================================================

State (:func:`features`, 10 values, all integers; :data:`FEATURE_NAMES`)::

    =====  =================  ==========  ===============================================
    Index  Feature            Range       From RAM
    =====  =================  ==========  ===============================================
    0      can_jump           0-1         on ground and A not held (0x001D, 0x000D)
    1      on_ground          0-1         Player_State == 0 (0x001D)
    2      can_shoot          0-1         fire Mario and a free fireball slot (0x0756,
                                          0x0024-0x0025)
    3      direction          0-8         3 * (sy + 1) + (sx + 1), sx = sign(x speed) (+
                                          right), sy = sign(-y speed) (+ up): 4 standing
                                          still, 5 right, 3 left, 7 up, 1 down, ...
    4      mode               0-2         small, large, fire (0x0756)
    5      enemies_close      0-255       bit k: an enemy within 1 cell in direction k
    6      enemies_mid        0-255       bit k: an enemy 2-3 cells away in direction k
    7      obstacles          0-15        bit k: a solid metatile in the column in front
                                          of Mario, k rows above his lowest cell (k = 0..3)
    8      closest_enemy_x    -10..10,11  cells right (+) of Mario of the closest enemy
                                          in the 21 x 21 cells around him; 11 = none
    9      closest_enemy_y    -10..10,11  cells below (+) Mario of that enemy; 11 = none
    =====  =================  ==========  ===============================================

Cells are the 16 x 16 px metatiles. Mario's cell is the one of his lowest 16 px (his feet), an
enemy's likewise, so a goomba walking at Mario is at (dx, 0). Directions (bit k of features 5
and 6) are the 8 compass sectors of the pixel offset, counter-clockwise from east: 0 E, 1 NE,
2 N, 3 NW, 4 W, 5 SW, 6 S, 7 SE (an enemy at exactly Mario's position counts as E). "Within 1
cell" and "2-3 cells" are Chebyshev distances of the cell offsets. The thesis gives the
closest enemy as one number of 21^2 + 1 values; the PCA of Fig 4.2 weighs "closest enemy X" and
"closest enemy Y" separately, so the state keeps the two (:func:`closest_enemy_code` gives the
single 0-441 code). Solid metatiles (``obstacles``) are the non-zero ones except those the game
itself lets Mario pass (``ChkForNonSolids``: vine blank 0x26, coins 0xC2/0xC3, hidden blocks
0x5F/0x60).

Super actions (:data:`ACTION_BUTTONS`, 12): ``a = 4 * h + 2 * jump + run`` with ``h`` = 0 left,
1 right, 2 no direction (the thesis's order), ``jump`` the A button and ``run`` the B button
(run, and fire as fire Mario). Buttons are nes-py's joypad byte: right 0x80, left 0x40, B 0x02,
A 0x01.

Rewards (:func:`events` between two RAM snapshots, :func:`reward` of the counts; thesis
Sec 3.2: kill 10, mushroom 58, fire flower 64, coin 16, hidden block 24, finish 1024, hurt -42,
die -512):

* ``kills``: an enemy slot (same object kind in both snapshots) whose state gains bit 0x20 or
  0x04 (stomped goomba, stomped koopa into its shell, fireball / shell / bumped kill);
* ``mushrooms``: PlayerStatus 0 -> 1 (a small Mario gets a mushroom from every power-up block);
* ``flowers``: PlayerStatus 1 -> 2;
* ``coins``: the increase of CoinTally, modulo 100;
* ``hidden_blocks``: a hidden block metatile (0x5F coin, 0x60 1-up) in one of the 3 columns
  around Mario and the 3 rows at and above his head changes (he bumped it);
* ``finished``: the flagpole slide (Player_State 3 with the flag or Bowser loaded, as
  gym-super-mario-bros reads it) or the end of a world (OperMode 2) begins;
* ``hurt``: PlayerStatus falls (large or fire back to small) while Mario lives;
* ``died``: dying (0x000E 0x0B or 0x06) or fallen into a pit (0x00B5 > 1) begins.

A power-up taken at the highest status changes no RAM this module reads, so it earns nothing
(the game gives points for it, and the score is not used: it mixes every event).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

RAM_SIZE = 2048

# --- addresses ----------------------------------------------------------------------------------
PREVIOUS_A_B_BUTTONS = 0x000D
GAME_ENGINE_SUBROUTINE = 0x000E
ENEMY_FLAG = 0x000F
ENEMY_ID = 0x0016
PLAYER_STATE = 0x001D
ENEMY_STATE = 0x001E
FIREBALL_STATE = 0x0024
PLAYER_FACING_DIR = 0x0033
PLAYER_X_SPEED = 0x0057
PLAYER_PAGE = 0x006D
ENEMY_PAGE = 0x006E
PLAYER_X = 0x0086
ENEMY_X = 0x0087
PLAYER_Y_SPEED = 0x009F
PLAYER_Y_HIGH = 0x00B5
ENEMY_Y_HIGH = 0x00B6
PLAYER_Y = 0x00CE
ENEMY_Y = 0x00CF
BLOCK_BUFFER = 0x0500
PLAYER_SIZE = 0x0754
PLAYER_STATUS = 0x0756
LEVEL_NUMBER = 0x075C
COIN_TALLY = 0x075E
WORLD_NUMBER = 0x075F
OPER_MODE = 0x0770

N_ENEMY_SLOTS = 5
A_BUTTON_HELD = 0x80          # in PreviousA_B_Buttons
DYING, DEAD = 0x0B, 0x06      # GameEngineSubroutine
ON_GROUND, FLAGPOLE = 0, 3    # Player_State
DEFEATED_BITS = 0x20 | 0x04   # Enemy_State: killed (falls upside down) | stomped
SMALL, LARGE, FIRE = 0, 1, 2  # PlayerStatus
MODE_NAMES = ('small', 'large', 'fire')
FINISH_IDS = (0x2D, 0x31)     # Bowser, the flagpole flag (gym-super-mario-bros' reading)
HIDDEN_BLOCKS = (0x5F, 0x60)  # hidden coin block, hidden 1-up block
NON_SOLID = (0x00, 0x26, 0xC2, 0xC3, 0x5F, 0x60)  # empty + the game's ChkForNonSolids
# Enemy_ID values that hurt Mario: walkers, fliers, swimmers, Bowser's flame, fire bars, Bowser.
# Not: 0x13 (unused), 0x16-0x1A (fireworks, frenzy controllers), lifts 0x24-0x2C, power-up
# 0x2E, vine 0x2F, flags 0x30-0x31, jumpspring 0x32, cannon 0x33, warp zone 0x34, toad 0x35.
HAZARD_IDS = frozenset([*range(0x00, 0x13), 0x14, 0x15, *range(0x1B, 0x20), 0x2D])

BLOCK_ROWS, BLOCK_COLS = 13, 16
BLOCK_PAGE_SIZE = BLOCK_ROWS * BLOCK_COLS
CELL_PX = 16
GRID_RADIUS = 10              # the 21 x 21 cells around Mario
ENEMY_ABSENT = GRID_RADIUS + 1
CLOSE_CELLS, MID_CELLS = 1, 3

FEATURE_NAMES = ('can_jump', 'on_ground', 'can_shoot', 'direction', 'mode', 'enemies_close',
                 'enemies_mid', 'obstacles', 'closest_enemy_x', 'closest_enemy_y')
N_FEATURES = len(FEATURE_NAMES)
FEATURE_LOW = np.array([0, 0, 0, 0, 0, 0, 0, 0, -GRID_RADIUS, -GRID_RADIUS], dtype=np.float64)
FEATURE_HIGH = np.array([1, 1, 1, 8, 2, 255, 255, 15, ENEMY_ABSENT, ENEMY_ABSENT],
                        dtype=np.float64)

# --- super actions ------------------------------------------------------------------------------
RIGHT, LEFT, B_BUTTON, A_BUTTON = 0x80, 0x40, 0x02, 0x01
_HORIZONTAL = (('left', LEFT), ('right', RIGHT), ('none', 0))
ACTION_NAMES = tuple(
    '+'.join([h] + (['jump'] if j else []) + (['run'] if r else []))
    for h, _ in _HORIZONTAL for j in (0, 1) for r in (0, 1))
ACTION_BUTTONS = tuple(
    bits | (A_BUTTON if j else 0) | (B_BUTTON if r else 0)
    for _, bits in _HORIZONTAL for j in (0, 1) for r in (0, 1))
N_ACTIONS = len(ACTION_BUTTONS)

# --- rewards ------------------------------------------------------------------------------------
EVENT_NAMES = ('kills', 'mushrooms', 'flowers', 'coins', 'hidden_blocks', 'finished', 'hurt',
               'died')
EVENT_REWARDS = (10.0, 58.0, 64.0, 16.0, 24.0, 1024.0, -42.0, -512.0)


class MarioEvents(NamedTuple):
    """Counts of the rewarded events between two RAM snapshots (or summed over several)."""

    kills: int = 0
    mushrooms: int = 0
    flowers: int = 0
    coins: int = 0
    hidden_blocks: int = 0
    finished: int = 0
    hurt: int = 0
    died: int = 0


# The hot path (features and events, once per emulator frame in the worker) reads single bytes:
# on a Python list of the 2,048 values that is ~10x faster than indexing the numpy array.
Ram = np.ndarray | list[int]


def _bytes(ram: Ram) -> list[int]:
    if isinstance(ram, list):
        if len(ram) != RAM_SIZE:
            msg = f'NES RAM must have {RAM_SIZE} bytes, got {len(ram)}'
            raise ValueError(msg)
        return ram
    arr = np.asarray(ram)
    if arr.shape != (RAM_SIZE,):
        msg = f'NES RAM must have shape ({RAM_SIZE},), got {arr.shape}'
        raise ValueError(msg)
    out: list[int] = arr.astype(np.int64).tolist()
    return out


def _signed(byte: int) -> int:
    return byte - 256 if byte >= 128 else byte


def _sign(v: int) -> int:
    return (v > 0) - (v < 0)


def _player(b: list[int]) -> tuple[int, int]:
    """Mario's level x of his centre and screen y of his bottom pixel + 1 (px)."""
    x = b[PLAYER_PAGE] * 256 + b[PLAYER_X] + 8
    y = (b[PLAYER_Y_HIGH] - 1) * 256 + b[PLAYER_Y] + 32
    return x, y


def _enemy_offsets(b: list[int]) -> list[tuple[int, int]]:
    mx, my = _player(b)
    out = []
    for i in range(N_ENEMY_SLOTS):
        if not b[ENEMY_FLAG + i] or b[ENEMY_ID + i] not in HAZARD_IDS:
            continue
        if b[ENEMY_Y_HIGH + i] != 1 or b[ENEMY_STATE + i] & 0x20:
            continue  # off screen vertically, or defeated and falling away
        ex = b[ENEMY_PAGE + i] * 256 + b[ENEMY_X + i] + 8
        ey = b[ENEMY_Y + i] + 24
        out.append((ex - mx, ey - my))
    return out


def enemy_offsets(ram: Ram) -> np.ndarray:
    """Pixel offsets ``(dx, dy)`` (N, 2) of the hazards on screen from Mario: the centre of
    each one's lowest cell minus the centre of Mario's lowest cell; +x right, +y down."""
    return np.array(_enemy_offsets(_bytes(ram)), dtype=np.int64).reshape(-1, 2)


def _cell(px: int) -> int:
    return (px + CELL_PX // 2) // CELL_PX


def cells(offsets_px: np.ndarray) -> np.ndarray:
    """Pixel offsets -> cell offsets (nearest cell)."""
    c: np.ndarray = np.floor_divide(np.asarray(offsets_px) + CELL_PX // 2, CELL_PX)
    return c


def _sector(dx: int, dy: int) -> int:
    return round(math.atan2(-dy, dx) / (math.pi / 4)) % 8


def sector(offsets_px: np.ndarray) -> np.ndarray:
    """Compass sector 0..7 (E, NE, N, NW, W, SW, S, SE) of pixel offsets (+y down)."""
    off = np.asarray(offsets_px).reshape(-1, 2).tolist()
    return np.array([_sector(dx, dy) for dx, dy in off], dtype=np.int64)


def _direction(b: list[int]) -> int:
    sx = _sign(_signed(b[PLAYER_X_SPEED]))
    sy = _sign(-_signed(b[PLAYER_Y_SPEED]))
    return 3 * (sy + 1) + (sx + 1)


def direction(ram: Ram) -> int:
    """Mario's direction of motion 0..8 from his speeds (4: standing still)."""
    return _direction(_bytes(ram))


def _block(b: list[int], col: int, row: int) -> int:
    if not 0 <= row < BLOCK_ROWS:
        return 0
    page = (col // BLOCK_COLS) % 2
    return b[BLOCK_BUFFER + page * BLOCK_PAGE_SIZE + row * BLOCK_COLS + col % BLOCK_COLS]


def block_at(ram: Ram, col: int, row: int) -> int:
    """Metatile of level column ``col`` and block-buffer row ``row`` (0 outside rows 0-12)."""
    return _block(_bytes(ram), col, row)


def is_solid(metatile: int) -> bool:
    return metatile not in NON_SOLID


def _player_cell(b: list[int]) -> tuple[int, int]:
    """Level column and block-buffer row of Mario's lowest cell."""
    x, y = _player(b)
    return x // CELL_PX, (y - 1 - 32) // CELL_PX


def _obstacles(b: list[int]) -> int:
    col, row = _player_cell(b)
    front = col + (-1 if b[PLAYER_FACING_DIR] == 2 else 1)
    return sum(1 << k for k in range(4) if _block(b, front, row - k) not in NON_SOLID)


def obstacles(ram: Ram) -> int:
    """Bit k: the cell in front of Mario (his facing side), k rows above his lowest, is solid."""
    return _obstacles(_bytes(ram))


def _closest(off: list[tuple[int, int]]) -> tuple[int, int]:
    best, best_d2 = (ENEMY_ABSENT, ENEMY_ABSENT), -1
    for dx, dy in off:
        cx, cy = _cell(dx), _cell(dy)
        if abs(cx) > GRID_RADIUS or abs(cy) > GRID_RADIUS:
            continue
        d2 = dx * dx + dy * dy
        if best_d2 < 0 or d2 < best_d2:
            best, best_d2 = (cx, cy), d2
    return best


def closest_enemy(ram: Ram) -> tuple[int, int]:
    """Cell offset ``(x, y)`` of the closest hazard in the 21 x 21 cells around Mario, or
    ``(11, 11)`` (:data:`ENEMY_ABSENT`) when there is none."""
    return _closest(_enemy_offsets(_bytes(ram)))


def closest_enemy_code(x: int, y: int) -> int:
    """The thesis's single number for the closest enemy: ``(y + 10) * 21 + (x + 10)`` in
    0..440, 441 for none."""
    if x == ENEMY_ABSENT or y == ENEMY_ABSENT:
        return (2 * GRID_RADIUS + 1) ** 2
    return (y + GRID_RADIUS) * (2 * GRID_RADIUS + 1) + (x + GRID_RADIUS)


def _around(off: list[tuple[int, int]]) -> tuple[int, int]:
    close = mid = 0
    for dx, dy in off:
        dist = max(abs(_cell(dx)), abs(_cell(dy)))
        if dist <= CLOSE_CELLS:
            close |= 1 << _sector(dx, dy)
        elif dist <= MID_CELLS:
            mid |= 1 << _sector(dx, dy)
    return close, mid


def enemies_around(ram: Ram) -> tuple[int, int]:
    """``(close, mid)`` bitmasks over the 8 directions (see the module docstring)."""
    return _around(_enemy_offsets(_bytes(ram)))


def features(ram: Ram) -> np.ndarray:
    """The thesis's Mario state (10 integers as float64; see the module docstring)."""
    b = _bytes(ram)
    on_ground = int(b[PLAYER_STATE] == ON_GROUND)
    can_jump = int(on_ground and not b[PREVIOUS_A_B_BUTTONS] & A_BUTTON_HELD)
    mode = min(b[PLAYER_STATUS], FIRE)
    can_shoot = int(mode == FIRE and (b[FIREBALL_STATE] == 0 or b[FIREBALL_STATE + 1] == 0))
    off = _enemy_offsets(b)
    close, mid = _around(off)
    ex, ey = _closest(off)
    return np.array([can_jump, on_ground, can_shoot, _direction(b), mode, close, mid,
                     _obstacles(b), ex, ey], dtype=np.float64)


def _dying(b: list[int]) -> bool:
    return b[GAME_ENGINE_SUBROUTINE] in (DYING, DEAD) or b[PLAYER_Y_HIGH] > 1


def _finished(b: list[int]) -> bool:
    flag = any(b[ENEMY_ID + i] in FINISH_IDS for i in range(N_ENEMY_SLOTS))
    return (flag and b[PLAYER_STATE] == FLAGPOLE) or b[OPER_MODE] == 2


def _hidden_hits(p: list[int], r: list[int]) -> int:
    col, row = _player_cell(p)
    head = row - (1 if p[PLAYER_SIZE] == 0 else 0)  # big Mario is two cells tall
    hits = 0
    for c in (col - 1, col, col + 1):
        for rr in (head - 2, head - 1, head):
            before = _block(p, c, rr)
            if before in HIDDEN_BLOCKS and _block(r, c, rr) != before:
                hits += 1
    return hits


def events(prev: Ram, ram: Ram) -> MarioEvents:
    """The rewarded events between RAM snapshot ``prev`` and the next one, ``ram``."""
    p, r = _bytes(prev), _bytes(ram)
    kills = 0
    for i in range(N_ENEMY_SLOTS):
        same = (p[ENEMY_FLAG + i] and r[ENEMY_FLAG + i]
                and p[ENEMY_ID + i] == r[ENEMY_ID + i] and r[ENEMY_ID + i] in HAZARD_IDS)
        if same and not p[ENEMY_STATE + i] & DEFEATED_BITS \
                and r[ENEMY_STATE + i] & DEFEATED_BITS:
            kills += 1
    s0, s1 = min(p[PLAYER_STATUS], FIRE), min(r[PLAYER_STATUS], FIRE)
    return MarioEvents(
        kills=kills,
        mushrooms=int(s0 == SMALL and s1 >= LARGE),
        flowers=int(s1 == FIRE and s0 != FIRE),
        coins=(r[COIN_TALLY] - p[COIN_TALLY]) % 100,
        hidden_blocks=_hidden_hits(p, r),
        finished=int(_finished(r) and not _finished(p)),
        hurt=int(s1 < s0 and not _dying(r)),
        died=int(_dying(r) and not _dying(p)),
    )


def add_events(a: MarioEvents, b: MarioEvents) -> MarioEvents:
    return MarioEvents(*(x + y for x, y in zip(a, b, strict=True)))


def reward(ev: MarioEvents) -> float:
    """The thesis's reward of the event counts ``ev``."""
    return float(sum(n * w for n, w in zip(ev, EVENT_REWARDS, strict=True)))


def set_start_mode(ram: np.ndarray, mode: int) -> None:
    """Write a start mode (0 small, 1 large, 2 fire) into a (live) RAM array, in place."""
    if mode not in (SMALL, LARGE, FIRE):
        msg = f'mode must be 0 (small), 1 (large) or 2 (fire), got {mode!r}'
        raise ValueError(msg)
    ram[PLAYER_STATUS] = mode
    ram[PLAYER_SIZE] = 1 if mode == SMALL else 0


def stage_of(ram: Ram) -> tuple[int, int]:
    """``(world, stage)``, 1-based."""
    b = _bytes(ram)
    return b[WORLD_NUMBER] + 1, b[LEVEL_NUMBER] + 1
