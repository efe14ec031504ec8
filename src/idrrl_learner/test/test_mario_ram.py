"""The Mario state, super actions and rewards of thesis Sec 3.2, on RAM recorded from the emulator.

The fixtures in ``data/`` were recorded from the real emulator (nes-py 9.0.1, gym-super-mario-bros
9.1.0, stage 1-1) by ``data/record_mario_ram.py`` (see its docstring): ``mario_ram_states.npz``
holds one RAM per situation, ``mario_ram_events.npz`` 9 consecutive frames ending where the game
itself reports an event. What each test expects follows from the situation (Mario standing
still at the start, a goomba 20 px to his right, ...), not from running the code under test.
Situations the scripts do not reach (power-ups, the finish) edit the bytes the rule reads in a
recorded RAM, and say so.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from idrrl_learner.domains.mario import ram as m

DATA = Path(__file__).resolve().parent / 'data'


@pytest.fixture(scope='module')
def states() -> dict[str, np.ndarray]:
    with np.load(DATA / 'mario_ram_states.npz') as f:
        return {k: f[k] for k in f.files}


@pytest.fixture(scope='module')
def recorded_events() -> dict[str, np.ndarray]:
    with np.load(DATA / 'mario_ram_events.npz') as f:
        return {k: f[k] for k in f.files}


def feature(ram: np.ndarray, name: str) -> int:
    return int(m.features(ram)[m.FEATURE_NAMES.index(name)])


def over(seq: np.ndarray) -> m.MarioEvents:
    """The events summed over consecutive frames, as the worker sums them over a step."""
    total = m.MarioEvents()
    for a, b in zip(seq[:-1], seq[1:], strict=True):
        total = m.add_events(total, m.events(a, b))
    return total


def test_fixtures_are_real_nes_ram(states: dict[str, np.ndarray]) -> None:
    for name, ram in states.items():
        assert ram.shape == (2048,) and ram.dtype == np.uint8, name
        assert m.stage_of(ram) == (1, 1), name


def test_the_state_has_the_thesis_features_and_bounds(states: dict[str, np.ndarray]) -> None:
    assert m.FEATURE_NAMES == ('can_jump', 'on_ground', 'can_shoot', 'direction', 'mode',
                               'enemies_close', 'enemies_mid', 'obstacles', 'closest_enemy_x',
                               'closest_enemy_y')
    for name, ram in states.items():
        f = m.features(ram)
        assert f.shape == (10,) and np.all(f == np.round(f)), name
        assert np.all(f >= m.FEATURE_LOW) and np.all(f <= m.FEATURE_HIGH), name


# --- can jump / on ground ------------------------------------------------------------------------

@pytest.mark.parametrize(('situation', 'on_ground', 'can_jump'), [
    ('standing', 1, 1),
    ('running_right', 1, 1),
    ('jumping_right', 0, 0),
    # landed with A still held: on the ground, but the game starts no jump until A is released
    ('landed_a_held', 1, 0),
])
def test_on_ground_and_can_jump(states: dict[str, np.ndarray], situation: str, on_ground: int,
                                can_jump: int) -> None:
    assert feature(states[situation], 'on_ground') == on_ground
    assert feature(states[situation], 'can_jump') == can_jump


def test_can_jump_follows_the_a_button_bit(states: dict[str, np.ndarray]) -> None:
    ram = states['landed_a_held'].copy()
    ram[m.PREVIOUS_A_B_BUTTONS] &= ~m.A_BUTTON_HELD & 0xFF
    assert feature(ram, 'can_jump') == 1


# --- can shoot / mode ---------------------------------------------------------------------------

@pytest.mark.parametrize(('situation', 'mode', 'can_shoot'), [
    ('standing', 0, 0), ('large', 1, 0), ('fire', 2, 1),
    ('fire_both_fireballs', 2, 0),  # two fireballs in flight: the game allows no third
])
def test_mode_and_can_shoot(states: dict[str, np.ndarray], situation: str, mode: int,
                            can_shoot: int) -> None:
    assert feature(states[situation], 'mode') == mode
    assert feature(states[situation], 'can_shoot') == can_shoot


# --- direction ----------------------------------------------------------------------------------

@pytest.mark.parametrize(('situation', 'direction'), [
    ('standing', 4),        # still
    ('running_right', 5),   # right
    ('jumping_right', 8),   # up and right
])
def test_direction_of_recorded_motion(states: dict[str, np.ndarray], situation: str,
                                      direction: int) -> None:
    assert feature(states[situation], 'direction') == direction


@pytest.mark.parametrize(('x_speed', 'y_speed', 'direction'), [
    (0, 0, 4), (-20, 0, 3), (20, 0, 5), (0, -4, 7), (0, 3, 1), (-20, -4, 6), (20, 3, 2),
    (-20, 3, 0),
])
def test_direction_covers_the_nine_values(states: dict[str, np.ndarray], x_speed: int,
                                          y_speed: int, direction: int) -> None:
    ram = states['standing'].copy()
    ram[m.PLAYER_X_SPEED] = x_speed & 0xFF
    ram[m.PLAYER_Y_SPEED] = y_speed & 0xFF
    assert m.direction(ram) == direction


# --- obstacles ----------------------------------------------------------------------------------

def test_obstacles_see_the_two_cell_pipe(states: dict[str, np.ndarray]) -> None:
    # 1-1's first pipe is two metatiles tall: Mario's row and the one above are solid
    assert feature(states['pipe_ahead'], 'obstacles') == 0b0011
    assert feature(states['standing'], 'obstacles') == 0  # open ground at the start


def test_obstacles_look_the_way_mario_faces(states: dict[str, np.ndarray]) -> None:
    ram = states['pipe_ahead'].copy()
    ram[m.PLAYER_FACING_DIR] = 2  # facing left, away from the pipe
    assert feature(ram, 'obstacles') == 0


def test_obstacle_bits_are_rows_above_mario(states: dict[str, np.ndarray]) -> None:
    ram = states['standing'].copy()
    x = int(ram[m.PLAYER_PAGE]) * 256 + int(ram[m.PLAYER_X]) + 8
    col, row = x // 16 + 1, (int(ram[m.PLAYER_Y]) + 24 - 32) // 16
    addr = m.BLOCK_BUFFER + ((col // 16) % 2) * 208 + (row - 3) * 16 + col % 16
    ram[addr] = 0x51  # a brick 3 rows above Mario's feet, one column ahead
    assert feature(ram, 'obstacles') == 0b1000
    ram[addr] = 0xC2  # a coin is not an obstacle (the game's ChkForNonSolids)
    assert feature(ram, 'obstacles') == 0


# --- enemies ------------------------------------------------------------------------------------

def test_a_goomba_at_mid_range_and_close(states: dict[str, np.ndarray]) -> None:
    mid, close = m.features(states['goomba_mid']), m.features(states['goomba_close'])
    names = m.FEATURE_NAMES
    # recorded 36-44 px and 12-20 px to the right on the same ground: east, 2-3 and 1 cells
    assert (mid[names.index('enemies_mid')], mid[names.index('enemies_close')]) == (1, 0)
    assert (close[names.index('enemies_close')], close[names.index('enemies_mid')]) == (1, 0)
    assert mid[names.index('closest_enemy_y')] == close[names.index('closest_enemy_y')] == 0
    assert mid[names.index('closest_enemy_x')] in (2, 3)
    assert close[names.index('closest_enemy_x')] == 1


def test_no_enemy_is_absent(states: dict[str, np.ndarray]) -> None:
    f = m.features(states['standing'])
    assert f[5] == f[6] == 0
    assert (f[8], f[9]) == (m.ENEMY_ABSENT, m.ENEMY_ABSENT)
    assert m.closest_enemy_code(int(f[8]), int(f[9])) == 441


@pytest.mark.parametrize(('dx_px', 'dy_px', 'bit'), [
    (16, 0, 0), (16, -16, 1), (0, -16, 2), (-16, -16, 3), (-16, 0, 4), (-16, 16, 5), (0, 16, 6),
    (16, 16, 7),
])
def test_enemy_direction_bits(states: dict[str, np.ndarray], dx_px: int, dy_px: int,
                              bit: int) -> None:
    ram = states['goomba_close'].copy()
    mx = int(ram[m.PLAYER_PAGE]) * 256 + int(ram[m.PLAYER_X])
    ex = mx + dx_px
    ram[m.ENEMY_PAGE], ram[m.ENEMY_X] = ex // 256, ex % 256
    # Mario's lowest cell centre is y + 24, a goomba's y + 16 (see the module docstring)
    ram[m.ENEMY_Y] = int(ram[m.PLAYER_Y]) + 8 + dy_px
    close, mid = m.enemies_around(ram)
    assert (close, mid) == (1 << bit, 0)
    assert m.closest_enemy(ram) == (dx_px // 16, dy_px // 16)


def test_enemies_outside_the_grid_or_not_hazards_are_ignored(
        states: dict[str, np.ndarray]) -> None:
    ram = states['goomba_close'].copy()
    ram[m.ENEMY_ID] = 0x2E  # the power-up object
    assert m.enemy_offsets(ram).shape == (0, 2)
    ram = states['goomba_close'].copy()
    mx = int(ram[m.PLAYER_PAGE]) * 256 + int(ram[m.PLAYER_X])
    ram[m.ENEMY_PAGE], ram[m.ENEMY_X] = (mx + 11 * 16) // 256, (mx + 11 * 16) % 256
    assert m.closest_enemy(ram) == (m.ENEMY_ABSENT, m.ENEMY_ABSENT)


def test_closest_enemy_code_spans_the_thesis_range() -> None:
    codes = {m.closest_enemy_code(x, y) for x in range(-10, 11) for y in range(-10, 11)}
    assert codes == set(range(441))


# --- super actions ------------------------------------------------------------------------------

def test_twelve_super_actions_are_every_button_combination() -> None:
    assert m.N_ACTIONS == 12 and len(set(m.ACTION_BUTTONS)) == 12
    for a, buttons in enumerate(m.ACTION_BUTTONS):
        h, jump, run = a // 4, (a // 2) % 2, a % 2
        assert buttons & m.LEFT == (m.LEFT if h == 0 else 0)
        assert buttons & m.RIGHT == (m.RIGHT if h == 1 else 0)
        assert bool(buttons & m.A_BUTTON) == bool(jump)
        assert bool(buttons & m.B_BUTTON) == bool(run)
        assert buttons & ~(m.LEFT | m.RIGHT | m.A_BUTTON | m.B_BUTTON) == 0
    assert m.ACTION_NAMES[0] == 'left' and m.ACTION_NAMES[7] == 'right+jump+run'
    assert m.ACTION_NAMES[8] == 'none' and m.ACTION_BUTTONS[8] == 0


# --- rewards ------------------------------------------------------------------------------------

def test_thesis_reward_values() -> None:
    weights = dict(zip(m.EVENT_NAMES, m.EVENT_REWARDS, strict=True))
    assert weights == {'kills': 10, 'mushrooms': 58, 'flowers': 64, 'coins': 16,
                       'hidden_blocks': 24, 'finished': 1024, 'hurt': -42, 'died': -512}
    assert m.reward(m.MarioEvents(kills=2, coins=1, hurt=1)) == 20 + 16 - 42


@pytest.mark.parametrize(('recording', 'expected', 'reward'), [
    ('stomp', m.MarioEvents(kills=1), 10.0),
    ('coin', m.MarioEvents(coins=1), 16.0),
    ('die', m.MarioEvents(died=1), -512.0),
    ('hurt', m.MarioEvents(hurt=1), -42.0),
    # a hidden coin block gives its coin in the same frame
    ('hidden', m.MarioEvents(hidden_blocks=1, coins=1), 40.0),
])
def test_recorded_events(recorded_events: dict[str, np.ndarray], recording: str,
                         expected: m.MarioEvents, reward: float) -> None:
    seq = recorded_events[recording]
    assert seq.shape == (9, 2048)
    assert over(seq) == expected
    assert m.reward(over(seq)) == reward


def test_no_event_while_standing(states: dict[str, np.ndarray]) -> None:
    ram = states['standing']
    assert m.events(ram, ram) == m.MarioEvents()


def test_power_ups_change_the_status(states: dict[str, np.ndarray]) -> None:
    # edited: PlayerStatus as the game sets it on touching a mushroom (0 -> 1), a flower (1 -> 2)
    small, large, fire = states['standing'], states['large'], states['fire']
    assert m.events(small, large) == m.MarioEvents(mushrooms=1)
    assert m.events(large, fire) == m.MarioEvents(flowers=1)
    assert m.events(fire, large) == m.MarioEvents(hurt=1)


def test_coin_tally_wraps_at_100(states: dict[str, np.ndarray]) -> None:
    a, b = states['standing'].copy(), states['standing'].copy()
    a[m.COIN_TALLY], b[m.COIN_TALLY] = 99, 0  # the 100th coin (a 1-up) resets the tally
    assert m.events(a, b).coins == 1


def test_finish_at_the_flagpole_and_the_axe(states: dict[str, np.ndarray]) -> None:
    before = states['running_right'].copy()
    slide = before.copy()
    slide[m.ENEMY_FLAG + 1], slide[m.ENEMY_ID + 1] = 1, 0x31   # the flag is loaded
    before[m.ENEMY_FLAG + 1], before[m.ENEMY_ID + 1] = 1, 0x31
    slide[m.PLAYER_STATE] = m.FLAGPOLE                          # and Mario slides down
    assert m.events(before, slide) == m.MarioEvents(finished=1)
    assert m.events(slide, slide) == m.MarioEvents()            # counted once
    axe = states['running_right'].copy()
    axe[m.OPER_MODE] = 2
    assert m.events(states['running_right'], axe).finished == 1


def test_start_mode_writes_status_and_size(states: dict[str, np.ndarray]) -> None:
    ram = states['standing'].copy()
    for mode, size in ((0, 1), (1, 0), (2, 0)):
        m.set_start_mode(ram, mode)
        assert (ram[m.PLAYER_STATUS], ram[m.PLAYER_SIZE]) == (mode, size)
        assert feature(ram, 'mode') == mode
    with pytest.raises(ValueError, match='mode must be 0'):
        m.set_start_mode(ram, 3)


def test_wrong_ram_size_is_refused() -> None:
    with pytest.raises(ValueError, match=r'shape \(2048,\)'):
        m.features(np.zeros(100, dtype=np.uint8))
