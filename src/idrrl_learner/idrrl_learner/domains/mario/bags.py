"""Mario episodes as bags for the reel and for feedback: writing, recording, decoding.

Pure (no rclpy, no Qt). An episode becomes one rosbag2 (v9, MCAP) bag ``<run>/<number:05d>``
in the project's layout (:class:`idrrl_bags.writer.EpisodeBagWriter`, indexed in the run's
``index.json``), with the topics of :mod:`idrrl_interfaces.mario` (feature state, buttons
held, Mario's x, the screen at a reduced rate, ``/reward``, ``/episode/events``); the bag's
``custom_data`` says ``domain: mario``, the stage and the start mode.

* :func:`write_mario_episode` writes an episode given as arrays (states, actions, rewards,
  x positions and some frames); :func:`record_mario_episode` plays one in a
  :class:`~idrrl_learner.domains.mario.env.MarioEnv` built with ``frames=True`` and writes it;
  ``python -m idrrl_learner.domains.mario.bags`` does that for a few episodes (``--help``).
* :class:`MarioDecoder` (registered as bag decoder ``'mario'`` in
  :data:`idrrl_learner.feedback_bags.BAG_DECODERS`) reads the states and actions back, so
  that annotations on a Mario bag become per-step feedback like on the arm and the maze.
* :func:`encode_png`: an RGB frame as a PNG (zlib and struct only: no imaging library).

Time: state ``k`` is logged at ``t0_ns + k * frame_skip * NES_FRAME_NS`` (game time; the NES
runs 60.0988 frames per second), and every message of step ``k`` shares that log time, so an
annotation span ``[start_ns, end_ns]`` selects exactly the states stamped inside it. The
buttons of state ``k`` are the action taken in it; the reward logged with state ``k`` is that
of the step into it (0 with the start status at ``k = 0``); the frame logged with state ``k``
is the screen the state was read from.
"""

from __future__ import annotations

import argparse
import math
import struct
import sys
import zlib
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from idrrl_bags.errors import RecordingError
from idrrl_bags.run_index import EpisodeRecord, RunIndex, open_run
from idrrl_bags.writer import EpisodeBagWriter, FlushPolicy, TopicInfo
from idrrl_interfaces import arm as ifc
from idrrl_interfaces import mario as mi
from idrrl_interfaces.cdr import default_typestore
from idrrl_interfaces.qos import qos_profile_dict
from idrrl_learner.domains.mario import ram as mario_ram
from idrrl_learner.feedback import EpisodeStates
from idrrl_learner.feedback_bags import step_reward, write_whole_episode

REWARD_TYPE = 'geometry_msgs/msg/Vector3Stamped'
STRING_TYPE = 'std_msgs/msg/String'
IMAGE_FORMATS = (mi.PNG_FORMAT, mi.RGB8)
DEFAULT_FRAME_EVERY = 4

# Super action -> joypad byte, and back (the 12 bytes are distinct).
_ACTION_OF_BYTE = {int(b): a for a, b in enumerate(mario_ram.ACTION_BUTTONS)}

Policy = Callable[[np.ndarray, np.random.Generator], int]


def _topic(name: str, type_name: str, qos: Any = ifc.STATE_QOS) -> TopicInfo:
    return TopicInfo(name, type_name, (qos_profile_dict(qos),))


def mario_topics(image: str = mi.PNG_FORMAT) -> tuple[TopicInfo, ...]:
    """The topics of a Mario bag, Mario's x first: the reel's state plots tick the fields of
    the first topic that has messages by default (then the state's, without positions)."""
    frame_type = mi.COMPRESSED_IMAGE_TYPE if image == mi.PNG_FORMAT else mi.IMAGE_TYPE
    return (_topic(mi.POSITION_TOPIC, mi.POSITION_TYPE),
            _topic(mi.STATE_TOPIC, mi.STATE_TYPE),
            _topic(mi.BUTTONS_TOPIC, mi.BUTTONS_TYPE, ifc.COMMAND_QOS),
            _topic(mi.FRAME_TOPIC, frame_type),
            _topic(ifc.REWARD, REWARD_TYPE),
            _topic(ifc.EPISODE_EVENTS, STRING_TYPE, ifc.EVENTS_QOS))


# --------------------------------------------------------------------------------------------
# Frames
# --------------------------------------------------------------------------------------------

_PNG_SIGNATURE = b'\x89PNG\r\n\x1a\n'


def _png_chunk(tag: bytes, data: bytes) -> bytes:
    return (struct.pack('>I', len(data)) + tag + data
            + struct.pack('>I', zlib.crc32(tag + data) & 0xFFFFFFFF))


def _check_frame(frame: Any, what: str) -> np.ndarray:
    rgb = np.asarray(frame)
    if rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3 or 0 in rgb.shape:
        msg = (f'{what} must be an (H, W, 3) uint8 RGB array, got {rgb.dtype} of shape '
               f'{rgb.shape}')
        raise RecordingError(msg)
    return np.ascontiguousarray(rgb)


def encode_png(frame: np.ndarray, level: int = 6) -> bytes:
    """``frame`` ((H, W, 3) uint8 RGB) as a PNG file: 8-bit truecolour, no interlace, every
    row filter 0 (NES screens are flat colour: zlib alone takes a 60 x 64 screen from 11.5 KB
    to about 1 KB)."""
    rgb = _check_frame(frame, 'a PNG frame')
    h, w, _ = rgb.shape
    rows = np.zeros((h, 1 + 3 * w), dtype=np.uint8)  # column 0: the filter type byte (0)
    rows[:, 1:] = rgb.reshape(h, 3 * w)
    header = struct.pack('>IIBBBBB', w, h, 8, 2, 0, 0, 0)
    return (_PNG_SIGNATURE + _png_chunk(b'IHDR', header)
            + _png_chunk(b'IDAT', zlib.compress(rows.tobytes(), level))
            + _png_chunk(b'IEND', b''))


# --------------------------------------------------------------------------------------------
# Writing
# --------------------------------------------------------------------------------------------

class _Messages:
    """CDR bytes of a Mario bag's messages (the rosbags ROS2_JAZZY typestore)."""

    def __init__(self) -> None:
        self.store = default_typestore()
        self.t = self.store.types

    def _ser(self, msg: Any, type_name: str) -> bytes:
        return bytes(self.store.serialize_cdr(msg, type_name))

    def _header(self, stamp_ns: int) -> Any:
        sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
        return self.t['std_msgs/msg/Header'](self.t['builtin_interfaces/msg/Time'](sec, nanosec),
                                             mi.MARIO_FRAME_ID)

    def state(self, values: np.ndarray) -> bytes:
        t = self.t
        layout = t['std_msgs/msg/MultiArrayLayout'](
            [t['std_msgs/msg/MultiArrayDimension'](mi.STATE_DIM_LABEL, mi.N_FEATURES,
                                                   mi.N_FEATURES)], 0)
        return self._ser(t[mi.STATE_TYPE](layout, np.asarray(values, dtype=np.float64)),
                         mi.STATE_TYPE)

    def buttons(self, stamp_ns: int, action: int) -> bytes:
        byte = mario_ram.ACTION_BUTTONS[action]
        msg = self.t[mi.BUTTONS_TYPE](self._header(stamp_ns), np.zeros(0, dtype=np.float32),
                                      np.array(mi.buttons_of_byte(byte), dtype=np.int32))
        return self._ser(msg, mi.BUTTONS_TYPE)

    def position(self, stamp_ns: int, x_px: float) -> bytes:
        msg = self.t[mi.POSITION_TYPE](self._header(stamp_ns),
                                       self.t['geometry_msgs/msg/Point'](float(x_px), 0.0, 0.0))
        return self._ser(msg, mi.POSITION_TYPE)

    def frame(self, stamp_ns: int, rgb: np.ndarray, image: str) -> tuple[str, bytes]:
        if image == mi.PNG_FORMAT:
            data = np.frombuffer(encode_png(rgb), dtype=np.uint8)
            msg = self.t[mi.COMPRESSED_IMAGE_TYPE](self._header(stamp_ns), mi.PNG_FORMAT, data)
            return mi.COMPRESSED_IMAGE_TYPE, self._ser(msg, mi.COMPRESSED_IMAGE_TYPE)
        h, w, _ = rgb.shape
        msg = self.t[mi.IMAGE_TYPE](self._header(stamp_ns), h, w, mi.RGB8, 0, 3 * w,
                                    rgb.reshape(-1))
        return mi.IMAGE_TYPE, self._ser(msg, mi.IMAGE_TYPE)

    def reward(self, stamp_ns: int, reward: float, status: int, episode: int) -> bytes:
        msg = self.t[REWARD_TYPE](self._header(stamp_ns), self.t['geometry_msgs/msg/Vector3'](
            float(reward), float(status), float(episode)))
        return self._ser(msg, REWARD_TYPE)

    def string(self, text: str) -> bytes:
        return self._ser(self.t[STRING_TYPE](text), STRING_TYPE)


def mario_stamps(n_states: int, *, t0_ns: int = 0, frame_skip: int = 2) -> np.ndarray:
    """Log times of states ``0 .. n_states - 1``: ``t0 + k * frame_skip * NES_FRAME_NS``."""
    return int(t0_ns) + int(frame_skip) * mi.NES_FRAME_NS * np.arange(int(n_states),
                                                                      dtype=np.int64)


def _end_reason(terminated: bool, finished: bool) -> str:
    if not terminated:
        return mi.END_TIME_LIMIT
    return mi.END_FINISHED if finished else mi.END_DIED


def write_mario_episode(run: RunIndex, number: int, *, states: np.ndarray,
                        actions: np.ndarray, rewards: np.ndarray,
                        frames: Mapping[int, np.ndarray], terminated: bool,
                        finished: bool = False, sim_episode: int,
                        x_pos: np.ndarray | None = None,
                        stamps_ns: Sequence[int] | np.ndarray | None = None, t0_ns: int = 0,
                        frame_skip: int = 2, stage: tuple[int, int] | None = None,
                        start_mode: int | None = None, image: str = mi.PNG_FORMAT,
                        frame_every: int | None = None,
                        flush: FlushPolicy | None = None) -> EpisodeRecord:
    """Write one Mario episode as bag ``<run>/<number:05d>`` and add it to the run index.

    Args:
        run: The run (``idrrl_bags.run_index.open_run``).
        number: Episode number (the bag directory's; annotations name it).
        states: (K + 1, 10) the features of states ``s_0 .. s_K``.
        actions: (K,) super action (0-11) taken in ``s_k``.
        rewards: (K,) reward of the step from ``s_k`` to ``s_{k+1}``.
        frames: State index -> (H, W, 3) uint8 RGB screen of that state; the indices written
            (any subset of 0..K: :func:`record_mario_episode` keeps every ``frame_every``-th
            and the last).
        terminated: The episode ended in the game (death or finish), else by the time limit.
        finished: With ``terminated``: it ended by finishing the stage (else a death).
        sim_episode: The env's episode number (``/reward`` vector.z; 1 = first).
        x_pos: (K + 1,) Mario's x in the level (px) per state; None writes no
            ``/mario/position``.
        stamps_ns: (K + 1,) log times, increasing; default :func:`mario_stamps` from
            ``t0_ns`` and ``frame_skip``.
        t0_ns: Log time of state 0 when ``stamps_ns`` is None.
        frame_skip: Emulator frames per step (the stamps' spacing; written to the metadata).
        stage: ``(world, stage)``, written to the metadata (``stage: 1-1``).
        start_mode: 0 small, 1 large, 2 fire; written to the metadata (``start_mode: small``).
        image: ``'png'`` (sensor_msgs/CompressedImage, the default) or ``'rgb8'``
            (sensor_msgs/Image, raw).
        frame_every: Written to the metadata (what the frames' rate was); not used otherwise.
        flush: Flush policy of the writer (default: no fsync; these are experiment bags).

    Raises:
        RecordingError: Shapes that do not fit, an action out of range, a non-finite state or
            reward, a frame index outside 0..K or a frame that is not (H, W, 3) uint8, an
            unknown ``image`` format (the message says which and what was expected).
    """
    states = np.asarray(states, dtype=np.float64)
    actions = np.asarray(actions)
    rewards = np.asarray(rewards, dtype=np.float64)
    k = len(actions)
    if image not in IMAGE_FORMATS:
        msg = f'image must be one of {IMAGE_FORMATS}, got {image!r}'
        raise RecordingError(msg)
    stamps = ([int(t) for t in stamps_ns] if stamps_ns is not None
              else mario_stamps(k + 1, t0_ns=t0_ns, frame_skip=frame_skip).tolist())
    xs = None if x_pos is None else np.asarray(x_pos, dtype=np.float64)
    if (states.shape != (k + 1, mi.N_FEATURES) or rewards.shape != (k,) or actions.ndim != 1
            or len(stamps) != k + 1 or (xs is not None and xs.shape != (k + 1,))):
        msg = (f'Mario episode {number}: expected (K + 1, {mi.N_FEATURES}) states, K + 1 stamps '
               f'and x positions, K actions and rewards; got states {states.shape}, '
               f'{len(stamps)} stamps, x {None if xs is None else xs.shape}, actions '
               f'{actions.shape}, rewards {rewards.shape}')
        raise RecordingError(msg)
    if any(b <= a for a, b in zip(stamps, stamps[1:], strict=False)):
        msg = f'Mario episode {number}: stamps_ns must increase, got {stamps[:5]}...'
        raise RecordingError(msg)
    if not (np.isfinite(states).all() and np.isfinite(rewards).all()
            and (xs is None or np.isfinite(xs).all())):
        msg = f'Mario episode {number}: states, rewards and x positions must be finite'
        raise RecordingError(msg)
    if actions.size and not np.issubdtype(actions.dtype, np.integer):
        msg = f'Mario actions must be integers, got an array of {actions.dtype}'
        raise RecordingError(msg)
    out_of_range = (actions < 0) | (actions >= mario_ram.N_ACTIONS)
    if out_of_range.any():
        bad = int(np.flatnonzero(out_of_range)[0])
        msg = (f'Mario actions must be in 0..{mario_ram.N_ACTIONS - 1}, got {int(actions[bad])} '
               f'at index {bad}')
        raise RecordingError(msg)
    frame_items = sorted(((int(i), _check_frame(f, f'frame {i}')) for i, f in frames.items()),
                         key=lambda item: item[0])
    outside = [i for i, _ in frame_items if not 0 <= i <= k]
    if outside:
        msg = f'Mario episode {number}: frame indices must be in 0..{k}, got {outside[:5]}'
        raise RecordingError(msg)
    frame_at = dict(frame_items)
    ser = _Messages()
    ret = float(rewards.sum())
    reason = _end_reason(bool(terminated), bool(finished))
    final_status = ifc.STATUS_TERMINATED if terminated else ifc.STATUS_TRUNCATED
    custom = {'run_id': run.run_id, 'episode': str(number), 'sim_episode': str(sim_episode),
              'partial': 'false', 'domain': mi.DOMAIN, 'frame_skip': str(int(frame_skip)),
              'image': image}
    if stage is not None:
        custom['stage'] = f'{int(stage[0])}-{int(stage[1])}'
    if start_mode is not None:
        custom['start_mode'] = mi.MODE_NAMES[int(start_mode)]
    if frame_every is not None:
        custom['frame_every'] = str(int(frame_every))
    acts = [int(a) for a in actions.tolist()]
    rewards_l = rewards.tolist()

    def body(writer: EpisodeBagWriter) -> None:
        for i in range(k + 1):
            t = stamps[i]
            r, status = step_reward(i, k, rewards_l, final_status)
            writer.write(ifc.REWARD, REWARD_TYPE, t, ser.reward(t, r, status, sim_episode))
            writer.write(mi.STATE_TOPIC, mi.STATE_TYPE, t, ser.state(states[i]))
            if xs is not None:
                writer.write(mi.POSITION_TOPIC, mi.POSITION_TYPE, t, ser.position(t, xs[i]))
            if i < k:
                writer.write(mi.BUTTONS_TOPIC, mi.BUTTONS_TYPE, t, ser.buttons(t, acts[i]))
            rgb = frame_at.get(i)
            if rgb is not None:
                type_name, data = ser.frame(t, rgb, image)
                writer.write(mi.FRAME_TOPIC, type_name, t, data)

    return write_whole_episode(run, number, topics=mario_topics(image), custom=custom,
                               flush=flush, stamps=stamps, sim_episode=sim_episode,
                               string=ser.string, body=body, event_return=ret,
                               record_return=ret, reason=reason)


def record_mario_episode(env: Any, run: RunIndex, number: int, *, policy: Policy,
                         rng: np.random.Generator, seed: int | None = None,
                         sim_episode: int | None = None,
                         frame_every: int = DEFAULT_FRAME_EVERY, image: str = mi.PNG_FORMAT,
                         t0_ns: int = 0) -> EpisodeRecord:
    """Play one episode of ``env`` with ``policy`` and write it as bag ``<run>/<number:05d>``.

    ``env`` is a :class:`~idrrl_learner.domains.mario.env.MarioEnv` built with ``frames=True``
    (its screen after every step is ``env.vector.last_frames[0]``); ``reset(seed=seed)``
    starts the episode (None: the env's generator goes on). ``policy(obs, rng)`` chooses
    each super action. The frames of every ``frame_every``-th state and of the last are
    written; ``sim_episode`` defaults to ``number + 1``.

    Raises:
        RecordingError: ``env`` gives no frames, or ``frame_every`` is not an int >= 1.
    """
    if isinstance(frame_every, bool) or not isinstance(frame_every, int) or frame_every < 1:
        msg = f'frame_every must be an int >= 1, got {frame_every!r}'
        raise RecordingError(msg)
    vector = env.vector
    if not getattr(vector, 'frames', False):
        msg = 'record_mario_episode needs a MarioEnv built with frames=True'
        raise RecordingError(msg)

    def screen() -> np.ndarray:
        frame = vector.last_frames[0]
        if frame is None:
            msg = 'the Mario env returned no frame (built with frames=True?)'
            raise RecordingError(msg)
        return np.array(frame, dtype=np.uint8)  # a copy: the env reuses nothing, but be sure

    obs, info = env.reset(seed=seed)
    states, actions, rewards = [np.asarray(obs, dtype=np.float64)], [], []
    xs = [int(info['x_pos'])]
    frames = {0: screen()}
    stage, start_mode = tuple(info['stage']), int(info['start_mode'])
    term = trunc = finished = False
    while not (term or trunc):
        a = int(policy(states[-1], rng))
        obs, r, term, trunc, info = env.step(a)
        states.append(np.asarray(obs, dtype=np.float64))
        actions.append(a)
        rewards.append(float(r))
        xs.append(int(info['x_pos']))
        k = len(actions)
        finished = bool(info.get('reached_goal', False))
        if k % frame_every == 0 or term or trunc:
            frames[k] = screen()
    return write_mario_episode(
        run, number, states=np.array(states), actions=np.array(actions, dtype=np.int64),
        rewards=np.array(rewards), frames=frames, terminated=bool(term), finished=finished,
        sim_episode=number + 1 if sim_episode is None else sim_episode,
        x_pos=np.array(xs, dtype=np.float64), t0_ns=t0_ns,
        frame_skip=int(getattr(vector, 'frame_skip', 2)), stage=(int(stage[0]), int(stage[1])),
        start_mode=start_mode, image=image, frame_every=frame_every)


# --------------------------------------------------------------------------------------------
# Reading
# --------------------------------------------------------------------------------------------

class MarioDecoder:
    """``/mario/state`` -> the 10 features per state; actions from ``/mario/buttons``.

    A state message that is not 10 finite values is skipped (bags are input: validated); a
    buttons message whose 8 buttons are no super action, or that comes before the first
    state, leaves the action of its state at -1.
    """

    n_states = mi.N_FEATURES

    def __init__(self, *, state_topic: str = mi.STATE_TOPIC,
                 buttons_topic: str = mi.BUTTONS_TOPIC) -> None:
        self.state_topic = state_topic
        self.buttons_topic = buttons_topic
        self.topics: tuple[str, ...] = (state_topic, buttons_topic)

    def decode(self, messages: Mapping[str, Sequence[Any]], start_ns: int,
               end_ns: int) -> EpisodeStates:
        rows: list[tuple[int, np.ndarray]] = []
        for m in messages.get(self.state_topic, []):
            values = np.asarray(m.msg.data, dtype=np.float64)
            if values.shape == (mi.N_FEATURES,) and np.isfinite(values).all():
                rows.append((int(m.log_time_ns), values))
        rows.sort(key=lambda r: r[0])
        stamps = np.array([r[0] for r in rows], dtype=np.int64)
        states = np.array([r[1] for r in rows], dtype=np.float64).reshape(-1, mi.N_FEATURES)
        actions = np.full(len(rows), -1, dtype=np.int64)
        for m in messages.get(self.buttons_topic, []):
            i = int(np.searchsorted(stamps, int(m.log_time_ns), side='right')) - 1
            byte = mi.byte_of_buttons(list(m.msg.buttons))
            if i >= 0 and byte is not None:
                actions[i] = _ACTION_OF_BYTE.get(byte, -1)
        return EpisodeStates(stamps, states, actions, int(start_ns), int(end_ns))


# --------------------------------------------------------------------------------------------
# Command line
# --------------------------------------------------------------------------------------------

def _stage(text: str) -> tuple[int, int]:
    try:
        world, stage = (int(p) for p in text.split('-'))
    except ValueError as err:
        msg = f'a stage is WORLD-STAGE like 1-1, got {text!r}'
        raise argparse.ArgumentTypeError(msg) from err
    return world, stage


def _mode(text: str) -> int:
    if text not in mi.MODE_NAMES:
        msg = f'a mode is one of {", ".join(mi.MODE_NAMES)}, got {text!r}'
        raise argparse.ArgumentTypeError(msg)
    return mi.MODE_NAMES.index(text)


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog='python -m idrrl_learner.domains.mario.bags',
        description='Play Mario episodes on the NES emulator (.venv-mario) and write each as '
                    'an episode bag <bags-root>/<run-id>/<number> for the reel.')
    parser.add_argument('--bags-root', type=Path, default=Path('bags'),
                        help='directory of the runs (default: bags)')
    parser.add_argument('--run-id', default=None,
                        help='the run (default: a new UTC run id); an existing run goes on')
    parser.add_argument('--episodes', type=int, default=1, help='episodes to record')
    parser.add_argument('--policy', choices=('scripted', 'random'), default='scripted',
                        help="who plays: the scripted demonstrator (10%% random actions) or "
                             'uniformly random super actions')
    parser.add_argument('--seed', type=int, default=0, help='seed of stages, modes and policy')
    parser.add_argument('--stages', type=_stage, nargs='+', default=[(1, 1)],
                        help='stages drawn per episode, WORLD-STAGE (default 1-1)')
    parser.add_argument('--modes', type=_mode, nargs='+', default=[0],
                        help='start modes drawn per episode: small large fire (default small)')
    parser.add_argument('--max-steps', type=int, default=1000,
                        help='time limit in steps of frame-skip frames (default 1000)')
    parser.add_argument('--frame-skip', type=int, default=2, help='frames per step')
    parser.add_argument('--frame-every', type=int, default=DEFAULT_FRAME_EVERY,
                        help='write the screen of every Nth state (default 4)')
    parser.add_argument('--frame-stride', type=int, default=4,
                        help='downscale the screen by keeping every Nth row and column '
                             '(default 4: 60 x 64)')
    parser.add_argument('--image', choices=IMAGE_FORMATS, default=mi.PNG_FORMAT,
                        help='png (CompressedImage, default) or rgb8 (raw Image)')
    return parser.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    from idrrl_interfaces.run_ids import new_run_id
    from idrrl_learner.demonstrations import random_policy
    from idrrl_learner.domains.mario.env import MarioEnv
    from idrrl_learner.domains.mario.learner import scripted_policy

    policy: Policy = (scripted_policy if args.policy == 'scripted'
                      else random_policy(mario_ram.N_ACTIONS))
    run = open_run(args.bags_root, args.run_id or new_run_id())
    first = max((r.number for r in run.episodes), default=-1) + 1
    rng = np.random.default_rng(args.seed)
    with MarioEnv(stages=args.stages, modes=args.modes, frame_skip=args.frame_skip,
                  max_episode_steps=args.max_steps, frames=True,
                  frame_stride=args.frame_stride) as env:
        for n in range(first, first + args.episodes):
            rec = record_mario_episode(env, run, n, policy=policy, rng=rng,
                                       seed=args.seed if n == first else None,
                                       frame_every=args.frame_every, image=args.image)
            ret = 'nan' if rec.return_ is None or not math.isfinite(rec.return_) \
                else f'{rec.return_:g}'
            print(f'{run.episode_path(n)}: {rec.steps} steps, return {ret}, '
                  f'{rec.end_reason}, {rec.message_counts.get(mi.FRAME_TOPIC, 0)} frames')
    return 0


if __name__ == '__main__':
    sys.exit(main())
