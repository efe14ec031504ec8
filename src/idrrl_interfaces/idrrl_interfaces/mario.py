"""Mario episodes as bags describe them: topics, types, the features' names and how to read
them; rclpy-free and Qt-free.

A Mario episode bag (written by :mod:`idrrl_learner.domains.mario.bags`, read back by its
``MarioDecoder`` and shown by the reel's ``MarioView``) holds, per step ``k`` of the episode,
all at the log time of state ``k`` (``t0 + k * frame_skip * NES_FRAME_NS``: game time)

    ==================  =================================  ======================================
    topic               type                               content
    ==================  =================================  ======================================
    ``/mario/state``    std_msgs/msg/Float64MultiArray     the 10 features of state ``k``
                                                           (:data:`FEATURE_NAMES`; one dimension
                                                           labelled ``features``, size 10)
    ``/mario/buttons``  sensor_msgs/msg/Joy                the super action taken in state ``k``
                                                           as the NES buttons held: ``buttons``
                                                           8 entries 0/1 in :data:`BUTTON_NAMES`
                                                           order, ``axes`` empty (none after the
                                                           last state)
    ``/mario/position`` geometry_msgs/msg/PointStamped     frame ``mario``: ``point.x`` Mario's x
                                                           in the level, pixels (256 per page)
    ``/mario/frame``    sensor_msgs/msg/CompressedImage    the screen after step ``k``
                        (or sensor_msgs/msg/Image)         (downscaled by the env's
                                                           ``frame_stride``), every
                                                           ``frame_every``-th step and the last
                                                           one: format ``png`` (RGB), or a raw
                                                           ``rgb8`` Image
    ``/reward``         geometry_msgs/msg/Vector3Stamped   as on the arm and the maze: vector.x
                                                           the reward of the step into state
                                                           ``k``, vector.y status, vector.z
                                                           episode
    ``/episode/events`` std_msgs/msg/String                JSON start / end (reasons
                                                           ``finished``, ``died``,
                                                           ``time_limit``)
    ==================  =================================  ======================================

The bag's ``custom_data`` names the domain (``domain: mario``), the stage (``stage: 1-1``),
the start mode (``start_mode: small``), ``frame_skip`` and ``frame_every``.

:data:`FEATURE_NAMES` repeats :data:`idrrl_learner.domains.mario.ram.FEATURE_NAMES` (that
module is loaded by path in the emulator's Python 3.13 and imports nothing of the project; a
test keeps the two equal).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

DOMAIN = 'mario'
MARIO_FRAME_ID = 'mario'

STATE_TOPIC = '/mario/state'
BUTTONS_TOPIC = '/mario/buttons'
POSITION_TOPIC = '/mario/position'
FRAME_TOPIC = '/mario/frame'

STATE_TYPE = 'std_msgs/msg/Float64MultiArray'
BUTTONS_TYPE = 'sensor_msgs/msg/Joy'
POSITION_TYPE = 'geometry_msgs/msg/PointStamped'
COMPRESSED_IMAGE_TYPE = 'sensor_msgs/msg/CompressedImage'
IMAGE_TYPE = 'sensor_msgs/msg/Image'
FRAME_TYPES = (COMPRESSED_IMAGE_TYPE, IMAGE_TYPE)
PNG_FORMAT = 'png'
RGB8 = 'rgb8'

STATE_DIM_LABEL = 'features'

# NTSC NES: 60.0988 frames per second (a step is frame_skip frames).
NES_FRAME_NS = 16_639_267

FEATURE_NAMES = ('can_jump', 'on_ground', 'can_shoot', 'direction', 'mode', 'enemies_close',
                 'enemies_mid', 'obstacles', 'closest_enemy_x', 'closest_enemy_y')
N_FEATURES = len(FEATURE_NAMES)
MODE_NAMES = ('small', 'large', 'fire')
ENEMY_ABSENT = 11

# The NES joypad byte, bit 7 first (nes-py's order): right 0x80 ... A 0x01.
BUTTON_NAMES = ('right', 'left', 'down', 'up', 'start', 'select', 'B', 'A')
N_BUTTONS = len(BUTTON_NAMES)

# Compass sectors of the enemy bit fields (bit k), and the direction code's arrows
# (3 (sy + 1) + (sx + 1), +y up).
SECTOR_NAMES = ('E', 'NE', 'N', 'NW', 'W', 'SW', 'S', 'SE')
DIRECTION_NAMES = ('down-left', 'down', 'down-right', 'left', 'still', 'right', 'up-left',
                   'up', 'up-right')

END_FINISHED = 'finished'
END_DIED = 'died'
END_TIME_LIMIT = 'time_limit'


def buttons_of_byte(byte: int) -> list[int]:
    """The 8 buttons (0/1, :data:`BUTTON_NAMES` order) of a joypad byte."""
    return [(int(byte) >> (7 - i)) & 1 for i in range(N_BUTTONS)]


def byte_of_buttons(buttons: Sequence[int]) -> int | None:
    """The joypad byte of 8 buttons; None unless there are exactly 8, each 0 or 1."""
    values = [int(b) for b in buttons]
    if len(values) != N_BUTTONS or any(v not in (0, 1) for v in values):
        return None
    return sum(v << (7 - i) for i, v in enumerate(values))


def pressed(buttons: Sequence[int]) -> str:
    """``'right+B+A'``: the held buttons' names, ``'none'`` when none is."""
    names = [n for n, b in zip(BUTTON_NAMES, buttons, strict=False) if int(b)]
    return '+'.join(names) if names else 'none'


def _sectors(bits: int) -> str:
    names = [SECTOR_NAMES[k] for k in range(8) if bits >> k & 1]
    return ' '.join(names) if names else '-'


def describe_features(values: Sequence[float]) -> list[tuple[str, str]]:
    """``(name, readable value)`` of each feature of a state (:data:`FEATURE_NAMES` order):
    the direction's and the mode's names, the enemy sectors, the obstacle rows as bits.
    A state of another length, or with a value that is not finite, gives one
    ``('state', ...)`` entry saying so."""
    if len(values) != N_FEATURES:
        return [('state', f'{len(values)} values, expected {N_FEATURES}')]
    if not all(math.isfinite(float(x)) for x in values):
        return [('state', 'not finite: ' + ', '.join(f'{float(x):g}' for x in values))]
    v = [int(round(float(x))) for x in values]
    out = [('can_jump', 'yes' if v[0] else 'no'), ('on_ground', 'yes' if v[1] else 'no'),
           ('can_shoot', 'yes' if v[2] else 'no')]
    d = v[3]
    out.append(('direction', f'{d} ({DIRECTION_NAMES[d]})' if 0 <= d < 9 else str(d)))
    out.append(('mode', f'{v[4]} ({MODE_NAMES[v[4]]})' if 0 <= v[4] < 3 else str(v[4])))
    out.append(('enemies_close', f'{v[5]} ({_sectors(v[5])})'))
    out.append(('enemies_mid', f'{v[6]} ({_sectors(v[6])})'))
    out.append(('obstacles', f'{v[7]} ({v[7] & 0xF:04b}: rows 3..0 ahead)'))
    if v[8] == ENEMY_ABSENT or v[9] == ENEMY_ABSENT:
        out.append(('closest_enemy', 'none within 10 cells'))
    else:
        out.append(('closest_enemy', f'{v[8]:+d} cells right, {v[9]:+d} cells below'))
    return out
