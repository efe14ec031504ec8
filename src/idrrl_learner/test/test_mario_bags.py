"""Mario episode bags: written from synthetic episodes and read back (states, actions, frames,
metadata), the decoder registered as 'mario', annotations resolved through the bags, the
recorder on a stand-in env, and (slow, needs .venv-mario) a real emulator episode by the CLI.
"""

from __future__ import annotations

import zlib
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from idrrl_bags.errors import RecordingError
from idrrl_bags.run_index import open_run, read_run_index
from idrrl_bags.writer import EpisodeBagWriter, FlushPolicy, TopicInfo
from idrrl_interfaces import arm as ifc
from idrrl_interfaces import mario as mi
from idrrl_interfaces.annotations import Annotation, AnnotationSet
from idrrl_interfaces.cdr import default_typestore
from idrrl_learner.domains.mario import emulator_missing, ram
from idrrl_learner.domains.mario.bags import (
    MarioDecoder,
    encode_png,
    mario_stamps,
    record_mario_episode,
    write_mario_episode,
)
from idrrl_learner.domains.mario.env import mario_spec
from idrrl_learner.feedback import EpisodeStates, FeedbackConfig, HumanFeedback
from idrrl_learner.feedback_bags import (
    BAG_DECODERS,
    BagEpisodeSource,
    Message,
    bag_decoder,
    read_episode_states,
)

H, W = 60, 64


def synthetic_states(rng: np.random.Generator, n: int) -> np.ndarray:
    """``n`` states inside the features' ranges (integers, as the RAM gives them)."""
    low, high = ram.FEATURE_LOW.astype(np.int64), ram.FEATURE_HIGH.astype(np.int64)
    return rng.integers(low, high + 1, size=(n, ram.N_FEATURES)).astype(np.float64)


def synthetic_frame(k: int) -> np.ndarray:
    """A screen whose colour says its step; a white pixel at (k % H, 2 k % W)."""
    frame = np.empty((H, W, 3), dtype=np.uint8)
    frame[...] = ((5 * k) % 256, (255 - 3 * k) % 256, 90)
    frame[k % H, (2 * k) % W] = 255
    return frame


def synthetic_episode(steps: int = 30, seed: int = 0) -> dict[str, Any]:
    rng = np.random.default_rng(seed)
    return {
        'states': synthetic_states(rng, steps + 1),
        'actions': rng.integers(ram.N_ACTIONS, size=steps),
        'rewards': rng.choice([0.0, 0.0, 0.0, 10.0, 16.0, -42.0], size=steps),
        'x_pos': 40.0 + np.cumsum(np.r_[0, rng.integers(0, 4, size=steps)]),
        'frames': {k: synthetic_frame(k) for k in [*range(0, steps + 1, 4), steps]},
    }


def write(tmp_path: Path, run_id: str = 'mario1', number: int = 0, steps: int = 30,
          seed: int = 0, **kw: Any) -> tuple[Any, Any, dict[str, Any]]:
    ep = synthetic_episode(steps, seed)
    run = open_run(tmp_path, run_id)
    options = {'terminated': True, 'finished': False, 'sim_episode': number + 1,
               't0_ns': 3 * 10**9, 'stage': (1, 2), 'start_mode': 1, 'frame_every': 4}
    options.update(kw)
    rec = write_mario_episode(run, number, states=ep['states'], actions=ep['actions'],
                              rewards=ep['rewards'], frames=ep['frames'], x_pos=ep['x_pos'],
                              **options)
    return run, rec, ep


class FrameDecoder:
    """Reads ``/mario/frame`` as its 'states' (the messages are kept in ``self.frames``)."""

    topics = (mi.FRAME_TOPIC,)
    n_states = 1

    def __init__(self) -> None:
        self.frames: list[Message] = []

    def decode(self, messages: dict[str, list[Message]], start_ns: int,
               end_ns: int) -> EpisodeStates:
        self.frames = sorted(messages.get(mi.FRAME_TOPIC, []), key=lambda m: m.log_time_ns)
        stamps = np.array([m.log_time_ns for m in self.frames], dtype=np.int64)
        return EpisodeStates(stamps, np.zeros((len(stamps), 1)), None, start_ns, end_ns)


def unfilter_png(data: bytes) -> np.ndarray:
    """The pixels of a PNG that :func:`encode_png` wrote (RGB8, one IDAT, row filter 0)."""
    assert data[:8] == b'\x89PNG\r\n\x1a\n'
    w, h = int.from_bytes(data[16:20], 'big'), int.from_bytes(data[20:24], 'big')
    assert data[24:29] == bytes([8, 2, 0, 0, 0])  # 8 bit, truecolour, no interlace
    idat = data.index(b'IDAT')
    length = int.from_bytes(data[idat - 4:idat], 'big')
    rows = np.frombuffer(zlib.decompress(data[idat + 4:idat + 4 + length]), dtype=np.uint8)
    rows = rows.reshape(h, 1 + 3 * w)
    assert (rows[:, 0] == 0).all()
    return rows[:, 1:].reshape(h, w, 3)


def test_the_interfaces_describe_the_ram_modules_features_and_buttons() -> None:
    assert mi.FEATURE_NAMES == ram.FEATURE_NAMES and mi.N_FEATURES == ram.N_FEATURES
    assert mi.MODE_NAMES == ram.MODE_NAMES and mi.ENEMY_ABSENT == ram.ENEMY_ABSENT
    # The joypad bits: right 0x80 is button 0, A 0x01 button 7.
    assert mi.buttons_of_byte(ram.RIGHT) == [1, 0, 0, 0, 0, 0, 0, 0]
    assert mi.buttons_of_byte(ram.A_BUTTON)[mi.BUTTON_NAMES.index('A')] == 1
    assert mi.buttons_of_byte(ram.B_BUTTON)[mi.BUTTON_NAMES.index('B')] == 1
    for name, byte in zip(ram.ACTION_NAMES, ram.ACTION_BUTTONS, strict=True):
        buttons = mi.buttons_of_byte(byte)
        assert mi.byte_of_buttons(buttons) == byte
        shown = mi.pressed(buttons)
        assert ('right' in shown) == name.startswith('right')
        assert ('A' in shown.split('+')) == ('jump' in name)
    assert len(set(ram.ACTION_BUTTONS)) == ram.N_ACTIONS  # distinct: decodable
    assert mi.byte_of_buttons([1, 0]) is None and mi.byte_of_buttons([2] * 8) is None


def test_describe_features_reads_each_feature() -> None:
    state = [1, 0, 1, 5, 2, 0b00000011, 0, 0b0011, 3, -1]
    shown = dict(mi.describe_features(state))
    assert shown['can_jump'] == 'yes' and shown['on_ground'] == 'no'
    assert shown['direction'] == '5 (right)' and shown['mode'] == '2 (fire)'
    assert shown['enemies_close'] == '3 (E NE)' and shown['enemies_mid'] == '0 (-)'
    assert shown['obstacles'].startswith('3 (0011')
    assert shown['closest_enemy'] == '+3 cells right, -1 cells below'
    assert dict(mi.describe_features([0] * 8 + [11, 11]))['closest_enemy'] == \
        'none within 10 cells'
    assert mi.describe_features([1.0, 2.0]) == [('state', '2 values, expected 10')]
    assert mi.describe_features([np.nan] + [0.0] * 9)[0][1].startswith('not finite: nan, 0')


def test_png_frames_are_valid_pngs() -> None:
    frame = synthetic_frame(7)
    data = encode_png(frame)
    np.testing.assert_array_equal(unfilter_png(data), frame)
    assert len(data) < frame.nbytes / 4  # flat colour compresses
    pil = pytest.importorskip('PIL.Image')  # an independent decoder, where there is one
    import io

    with pil.open(io.BytesIO(data)) as img:
        assert img.mode == 'RGB' and img.size == (W, H)
        np.testing.assert_array_equal(np.asarray(img), frame)
    with pytest.raises(RecordingError, match=r'\(H, W, 3\) uint8 RGB array, got float64'):
        encode_png(frame.astype(np.float64))


def test_mario_bag_round_trip(tmp_path: Path) -> None:
    run, rec, ep = write(tmp_path)
    assert 'mario' in BAG_DECODERS
    decoder = bag_decoder('mario')
    assert isinstance(decoder, MarioDecoder) and decoder.n_states == 10
    path = run.episode_path(0)
    got = read_episode_states(path, decoder)
    stamps = mario_stamps(31, t0_ns=3 * 10**9, frame_skip=2)
    np.testing.assert_array_equal(got.stamps_ns, stamps)
    assert stamps[1] - stamps[0] == 2 * mi.NES_FRAME_NS
    np.testing.assert_array_equal(got.states, ep['states'])
    np.testing.assert_array_equal(got.actions[:-1], ep['actions'])
    assert got.actions[-1] == -1  # no action in the last state
    assert (got.start_ns, got.end_ns) == (int(stamps[0]), int(stamps[-1]))
    # The run index and the bag's counts: frames at 0, 4, ..., 28 and the last state (30).
    assert rec.steps == 30 and rec.end_reason == 'died'
    assert rec.return_ == pytest.approx(float(ep['rewards'].sum()))
    counts = rec.message_counts
    assert counts[mi.STATE_TOPIC] == 31 and counts[mi.BUTTONS_TOPIC] == 30
    assert counts[mi.POSITION_TOPIC] == 31 and counts[ifc.REWARD] == 31
    assert counts[mi.FRAME_TOPIC] == 9 and counts[ifc.EPISODE_EVENTS] == 2
    assert [r.number for r in read_run_index(run.run_dir).episodes] == [0]
    meta = yaml.safe_load((path / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    custom = meta['custom_data']
    assert custom['domain'] == 'mario' and custom['stage'] == '1-2'
    assert custom['start_mode'] == 'large' and custom['frame_every'] == '4'
    assert custom['image'] == 'png' and custom['frame_skip'] == '2'
    types = {t['topic_metadata']['name']: t['topic_metadata']['type']
             for t in meta['topics_with_message_count']}
    assert types[mi.FRAME_TOPIC] == 'sensor_msgs/msg/CompressedImage'
    assert types[mi.STATE_TOPIC] == 'std_msgs/msg/Float64MultiArray'
    assert types[mi.BUTTONS_TOPIC] == 'sensor_msgs/msg/Joy'
    # The frames: PNGs of the screens written, each at its state's log time.
    frames = FrameDecoder()
    read_episode_states(path, frames)
    assert [m.log_time_ns for m in frames.frames] == [int(stamps[k]) for k in ep['frames']]
    for m, (k, frame) in zip(frames.frames, ep['frames'].items(), strict=True):
        assert m.msg.format == 'png' and m.msg.header.frame_id == 'mario'
        np.testing.assert_array_equal(unfilter_png(bytes(m.msg.data)), frame, err_msg=str(k))


def test_raw_rgb8_frames(tmp_path: Path) -> None:
    run, rec, ep = write(tmp_path, image='rgb8', steps=9)
    frames = FrameDecoder()
    read_episode_states(run.episode_path(0), frames)
    assert len(frames.frames) == 4  # 0, 4, 8 and 9
    for m, frame in zip(frames.frames, ep['frames'].values(), strict=True):
        img = m.msg
        assert (img.height, img.width, img.encoding, img.step) == (H, W, 'rgb8', 3 * W)
        np.testing.assert_array_equal(np.asarray(img.data).reshape(H, W, 3), frame)
    assert read_episode_states(run.episode_path(0), MarioDecoder()).states.shape == (10, 10)


@pytest.mark.parametrize(('terminated', 'finished', 'reason', 'status'), [
    (True, False, 'died', ifc.STATUS_TERMINATED),
    (True, True, 'finished', ifc.STATUS_TERMINATED),
    (False, False, 'time_limit', ifc.STATUS_TRUNCATED),
])
def test_end_reasons_and_the_last_status(tmp_path: Path, terminated: bool, finished: bool,
                                         reason: str, status: int) -> None:
    run, rec, _ = write(tmp_path, steps=5, terminated=terminated, finished=finished)
    assert rec.end_reason == reason

    class Rewards:
        topics = (ifc.REWARD,)
        n_states = 3

        def decode(self, messages: dict[str, list[Message]], start_ns: int,
                   end_ns: int) -> EpisodeStates:
            ms = messages[ifc.REWARD]
            return EpisodeStates(np.array([m.log_time_ns for m in ms]),
                                 np.array([[m.msg.vector.x, m.msg.vector.y, m.msg.vector.z]
                                           for m in ms]), None, start_ns, end_ns)

    got = read_episode_states(run.episode_path(0), Rewards()).states
    assert got[0, 1] == ifc.STATUS_START and got[-1, 1] == status
    assert (got[1:-1, 1] == ifc.STATUS_RUNNING).all() and (got[:, 2] == 1).all()


def test_the_writer_names_what_is_wrong(tmp_path: Path) -> None:
    run = open_run(tmp_path, 'bad')
    ep = synthetic_episode(4)
    kw: dict[str, Any] = {'states': ep['states'], 'actions': ep['actions'],
                          'rewards': ep['rewards'], 'frames': {}, 'terminated': False,
                          'sim_episode': 1}
    cases = [
        ({'states': ep['states'][:, :9]}, r'expected \(K \+ 1, 10\) states.*\(5, 9\)'),
        ({'rewards': ep['rewards'][:3]}, r'rewards \(3,\)'),
        ({'x_pos': np.zeros(4)}, r'x \(4,\)'),
        ({'actions': np.array([0, 1, 12, 3])}, r'actions must be in 0\.\.11, got 12 at index 2'),
        ({'actions': np.array([0.0, 1.0, 2.0, 3.0])}, 'must be integers, got an array of float'),
        ({'frames': {5: synthetic_frame(0)}}, r'frame indices must be in 0\.\.4, got \[5\]'),
        ({'frames': {1: np.zeros((4, 4), dtype=np.uint8)}}, r'frame 1 must be an \(H, W, 3\)'),
        ({'image': 'jpeg'}, r"image must be one of \('png', 'rgb8'\), got 'jpeg'"),
        ({'stamps_ns': [0, 1, 1, 2, 3]}, 'stamps_ns must increase'),
        ({'rewards': np.array([0.0, np.nan, 0.0, 0.0])}, 'must be finite'),
    ]
    for change, match in cases:
        with pytest.raises(RecordingError, match=match):
            write_mario_episode(run, 0, **{**kw, **change})
    assert not run.episode_path(0).exists()  # every check comes before the bag is made


def test_the_decoder_skips_what_is_not_a_state(tmp_path: Path) -> None:
    """Bags are input: a state of another length or with NaN is no state; buttons that are no
    super action, or before the first state, give no action."""
    store = default_typestore()
    t = store.types

    def state(values: list[float]) -> bytes:
        layout = t['std_msgs/msg/MultiArrayLayout']([], 0)
        return bytes(store.serialize_cdr(t[mi.STATE_TYPE](layout, np.array(values, dtype=float)),
                                         mi.STATE_TYPE))

    def joy(ns: int, buttons: list[int]) -> bytes:
        header = t['std_msgs/msg/Header'](t['builtin_interfaces/msg/Time'](0, ns), 'mario')
        return bytes(store.serialize_cdr(t[mi.BUTTONS_TYPE](
            header, np.zeros(0, dtype=np.float32), np.array(buttons, dtype=np.int32)),
            mi.BUTTONS_TYPE))

    right = mi.buttons_of_byte(ram.ACTION_BUTTONS[ram.ACTION_NAMES.index('right')])
    path = tmp_path / 'odd' / '00000'
    with EpisodeBagWriter(path, [TopicInfo(mi.STATE_TOPIC, mi.STATE_TYPE),
                                 TopicInfo(mi.BUTTONS_TOPIC, mi.BUTTONS_TYPE)],
                          flush=FlushPolicy(fsync=False)) as w:
        w.write(mi.BUTTONS_TOPIC, mi.BUTTONS_TYPE, 5, joy(5, right))   # before any state
        w.write(mi.STATE_TOPIC, mi.STATE_TYPE, 10, state([1.0] * 10))
        w.write(mi.BUTTONS_TOPIC, mi.BUTTONS_TYPE, 10, joy(10, [0, 0, 0, 0, 1, 0, 0, 0]))
        w.write(mi.STATE_TOPIC, mi.STATE_TYPE, 20, state([1.0] * 9))
        w.write(mi.STATE_TOPIC, mi.STATE_TYPE, 30, state([np.nan] + [1.0] * 9))
        w.write(mi.STATE_TOPIC, mi.STATE_TYPE, 40, state([2.0] * 10))
        w.write(mi.BUTTONS_TOPIC, mi.BUTTONS_TYPE, 40, joy(40, right))
    got = read_episode_states(path, MarioDecoder())
    assert got.stamps_ns.tolist() == [10, 40]
    np.testing.assert_array_equal(got.states, [[1.0] * 10, [2.0] * 10])
    assert got.actions.tolist() == [-1, ram.ACTION_NAMES.index('right')]  # start: no action


def test_annotations_on_a_mario_bag_become_per_step_feedback(tmp_path: Path) -> None:
    run, _, ep = write(tmp_path, steps=40)
    write(tmp_path, number=1, steps=20, seed=1)
    stamps = mario_stamps(41, t0_ns=3 * 10**9)
    source = BagEpisodeSource(tmp_path, bag_decoder('mario'))
    fb = HumanFeedback(mario_spec(), FeedbackConfig(), source)
    span = Annotation('m1', 'mario1', 0, int(stamps[10]), int(stamps[19]), -1.0, 1, 1)
    rep = fb.apply(AnnotationSet('mario1', 1, (span,)))
    assert rep.accepted == 1 and rep.samples == 10
    np.testing.assert_array_equal(fb.samples().states, ep['states'][10:20])
    # A span inside one step's log time is that one state; one on another episode reads its
    # own bag.
    one = Annotation('m2', 'mario1', 1, int(stamps[3]), int(stamps[3]), 1.0, 1, 1)
    rep = fb.apply(AnnotationSet('mario1', 2, (span, one)))
    assert rep.accepted == 2 and rep.samples == 11 and source.reads == 2
    other = synthetic_episode(20, 1)['states'][3]
    assert (fb.samples().states == other).all(axis=1).any()


class StandInMario:
    """What :func:`record_mario_episode` uses of a MarioEnv: reset, step, vector.frames,
    vector.frame_skip, vector.last_frames; the episode dies at step ``die_at``."""

    def __init__(self, die_at: int = 10, frames: bool = True) -> None:
        self.die_at = die_at
        self.vector = type('V', (), {'frames': frames, 'frame_skip': 3,
                                     'last_frames': [None]})()
        self.k = 0
        self.rng = np.random.default_rng(5)
        self.states: list[np.ndarray] = []

    def _obs(self) -> np.ndarray:
        self.vector.last_frames[0] = synthetic_frame(self.k)
        obs = synthetic_states(self.rng, 1)[0]
        self.states.append(obs)
        return obs

    def _info(self) -> dict[str, Any]:
        return {'x_pos': 40 + 2 * self.k, 'stage': (1, 1), 'start_mode': 0,
                'reached_goal': False}

    def reset(self, *, seed: int | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        self.k = 0
        return self._obs(), self._info()

    def step(self, action: int) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        assert 0 <= action < ram.N_ACTIONS
        self.k += 1
        dead = self.k == self.die_at
        return self._obs(), -512.0 if dead else 0.0, dead, False, self._info()


def test_record_an_episode_from_an_env(tmp_path: Path) -> None:
    env = StandInMario(die_at=10)
    run = open_run(tmp_path, 'rec')
    rec = record_mario_episode(env, run, 0, policy=lambda obs, rng: int(rng.integers(12)),
                               rng=np.random.default_rng(0), frame_every=4)
    assert rec.steps == 10 and rec.end_reason == 'died' and rec.return_ == -512.0
    assert rec.message_counts[mi.FRAME_TOPIC] == 4  # states 0, 4, 8 and the last (10)
    got = read_episode_states(run.episode_path(0), MarioDecoder())
    np.testing.assert_array_equal(got.states, np.array(env.states))
    np.testing.assert_array_equal(got.stamps_ns, mario_stamps(11, frame_skip=3))
    frames = FrameDecoder()
    read_episode_states(run.episode_path(0), frames)
    for m, k in zip(frames.frames, (0, 4, 8, 10), strict=True):
        np.testing.assert_array_equal(unfilter_png(bytes(m.msg.data)), synthetic_frame(k))
    meta = yaml.safe_load((run.episode_path(0) / 'metadata.yaml').read_text())
    assert meta['rosbag2_bagfile_information']['custom_data']['stage'] == '1-1'
    with pytest.raises(RecordingError, match='frames=True'):
        record_mario_episode(StandInMario(frames=False), run, 1, policy=lambda o, r: 0,
                             rng=np.random.default_rng(0))
    with pytest.raises(RecordingError, match='frame_every must be an int >= 1, got 0'):
        record_mario_episode(env, run, 1, policy=lambda o, r: 0, rng=np.random.default_rng(0),
                             frame_every=0)


# --- the real emulator (slow: the study lane; skipped without .venv-mario) --------------------



@pytest.mark.slow
def test_the_cli_records_a_real_emulator_episode(tmp_path: Path,
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    missing = emulator_missing()
    if missing is not None:
        pytest.skip(f'Mario emulator: {missing}')
    from idrrl_learner.domains.mario.bags import main

    assert main(['--bags-root', str(tmp_path), '--run-id', 'emu', '--episodes', '2',
                 '--max-steps', '60', '--seed', '3']) == 0
    out = capsys.readouterr().out
    assert out.count('steps, return') == 2
    index = read_run_index(tmp_path / 'emu')
    assert [r.number for r in index.episodes] == [0, 1]
    for record in index.episodes:
        got = read_episode_states(tmp_path / 'emu' / record.path, bag_decoder('mario'))
        assert got.states.shape == (record.steps + 1, 10)
        assert (got.states >= ram.FEATURE_LOW).all() and (got.states <= ram.FEATURE_HIGH).all()
        assert (got.actions[:-1] >= 0).all()
        frames = FrameDecoder()
        read_episode_states(tmp_path / 'emu' / record.path, frames)
        screen = unfilter_png(bytes(frames.frames[0].msg.data))
        assert screen.shape == (60, 64, 3) and len(np.unique(screen.reshape(-1, 3), axis=0)) > 3
        assert len(frames.frames) == record.steps // 4 + 1 + (record.steps % 4 != 0)
