"""Feedback from real episode bags: maze bags written and read back, arm bags, broken bags."""

from __future__ import annotations

import numpy as np
import pytest
import yaml

from idrrl_bags.errors import RecordingError
from idrrl_bags.run_index import open_run
from idrrl_bags.writer import EpisodeBagWriter, FlushPolicy, TopicInfo
from idrrl_interfaces import arm as ifc
from idrrl_interfaces.annotations import Annotation, AnnotationSet
from idrrl_interfaces.cdr import default_typestore
from idrrl_interfaces.maze import domain_of as maze_domain_of
from idrrl_learner.domains.maze import MazeEnv, maze_spec
from idrrl_learner.domains.maze_code import MazeCodeEnv
from idrrl_learner.feedback import (
    EpisodeStates,
    FeedbackConfig,
    FeedbackSourceError,
    HumanFeedback,
)
from idrrl_learner.feedback_bags import (
    BAG_DECODERS,
    MAZE_CMD,
    MAZE_POSE,
    ArmDecoder,
    BagEpisodeSource,
    MazeDecoder,
    Message,
    _Serializer,
    bag_decoder,
    read_episode_states,
    write_maze_episode,
    write_pose_episode,
)

DT = 250_000_000


def record(tmp_path, run_id: str = 'run1', number: int = 0, steps: int = 40, seed: int = 0):
    env = MazeEnv(max_episode_steps=steps)
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    states, actions, rewards = [obs], [], []
    while True:
        a = int(rng.integers(9))
        obs, r, term, trunc, _ = env.step(a)
        states.append(obs)
        actions.append(a)
        rewards.append(r)
        if term or trunc:
            break
    run = open_run(tmp_path, run_id)
    stamps = 5 * 10**9 + DT * np.arange(len(states))
    rec = write_maze_episode(run, number, stamps_ns=stamps, states=np.array(states),
                             actions=np.array(actions), rewards=np.array(rewards),
                             terminated=term, sim_episode=number + 1)
    return run, rec, np.array(states), np.array(actions), stamps


def test_packed_cdr_equals_the_typestore_encoding() -> None:
    ser = _Serializer()
    assert ser.fast and ser.check()


def test_maze_bag_round_trip(tmp_path) -> None:
    run, rec, states, actions, stamps = record(tmp_path)
    assert rec.steps == 40 and rec.end_reason == 'time_limit'
    assert rec.message_counts[MAZE_POSE] == 41 and rec.message_counts[MAZE_CMD] == 40
    ep = read_episode_states(run.episode_path(0), MazeDecoder())
    np.testing.assert_allclose(ep.states, states, atol=1e-12)
    np.testing.assert_array_equal(ep.stamps_ns, stamps)
    np.testing.assert_array_equal(ep.actions[:-1], actions)
    assert ep.actions[-1] == -1  # no action in the last state
    assert (ep.start_ns, ep.end_ns) == (int(stamps[0]), int(stamps[-1]))


class CmdDecoder:
    """Reads /maze/cmd_vel as the 'state' (linear.x m/s, angular.z rad/s): the velocities."""

    topics = (MAZE_CMD,)
    n_states = 2

    def decode(self, messages: dict[str, list[Message]], start_ns: int,
               end_ns: int) -> EpisodeStates:
        cmds = sorted(messages.get(MAZE_CMD, []), key=lambda m: m.log_time_ns)
        return EpisodeStates(np.array([m.log_time_ns for m in cmds], dtype=np.int64),
                             np.array([(m.msg.twist.linear.x, m.msg.twist.angular.z)
                                       for m in cmds]).reshape(-1, 2), None, start_ns, end_ns)


def record_code(tmp_path, steps: int = 60, seed: int = 2):
    """A 'maze-code' episode of random actions (held for 10 steps) into run 'code1'."""
    env = MazeCodeEnv(max_episode_steps=steps)
    obs, _ = env.reset(seed=seed)
    states, actions, rewards = [obs], [], []
    while True:
        a = len(actions) // 10 % 3
        obs, r, term, trunc, _ = env.step(a)
        states.append(obs)
        actions.append(a)
        rewards.append(r)
        if term or trunc:
            break
    run = open_run(tmp_path, 'code1')
    stamps = 10**9 + 100_000_000 * np.arange(len(states))   # the code's 10 Hz
    rec = write_maze_episode(run, 0, stamps_ns=stamps, states=np.array(states),
                             actions=np.array(actions), rewards=np.array(rewards),
                             terminated=term, sim_episode=1, domain='maze-code')
    return run, rec, np.array(states), np.array(actions)


def test_maze_code_bag_round_trip(tmp_path) -> None:
    run, rec, states, actions = record_code(tmp_path)
    assert rec.steps == 60 and rec.end_reason == 'time_limit'
    assert set(actions.tolist()) == {0, 1, 2}
    path = run.episode_path(0)
    ep = read_episode_states(path, MazeDecoder(domain='maze-code'))
    np.testing.assert_allclose(ep.states, states, atol=1e-12)
    np.testing.assert_array_equal(ep.actions[:-1], actions)
    # /maze/cmd_vel carries the code's velocities: 0.5 m/s, and 0, +1 or -1 rad/s.
    got = read_episode_states(path, CmdDecoder()).states
    assert got.shape == (60, 2)
    np.testing.assert_array_equal(got[:, 0], 0.5)
    np.testing.assert_array_equal(got[:, 1], np.array([0.0, 1.0, -1.0])[actions])
    # The metadata names the domain, so a reader can tell the mazes apart.
    meta = yaml.safe_load((path / 'metadata.yaml').read_text())
    custom = meta['rosbag2_bagfile_information']['custom_data']
    assert custom['domain'] == 'maze-code' and maze_domain_of(custom) == 'maze-code'
    # Read with the text maze's velocity table, the actions are not recognised.
    wrong = read_episode_states(path, MazeDecoder())
    assert (wrong.actions == -1).all()


def test_bag_decoder_by_domain_name(tmp_path) -> None:
    # Each registered domain builds the decoder of its bags; the code maze's reads the
    # actions back that its own table wrote, the text maze's does not.
    assert sorted(BAG_DECODERS) == ['arm', 'arm-code', 'mario', 'maze', 'maze-code']
    run, _, states, actions = record_code(tmp_path)
    path = run.episode_path(0)
    ep = read_episode_states(path, bag_decoder('maze-code'))
    np.testing.assert_allclose(ep.states, states, atol=1e-12)
    np.testing.assert_array_equal(ep.actions[:-1], actions)
    assert (read_episode_states(path, bag_decoder('maze')).actions == -1).all()
    assert bag_decoder('maze', pose_topic='/other/pose').topics == ('/other/pose', MAZE_CMD)
    arm_text, arm_code = bag_decoder('arm'), bag_decoder('arm-code')
    assert isinstance(arm_text, ArmDecoder) and (arm_text.n_states, arm_code.n_states) == (12, 9)
    assert bag_decoder('arm-code', noop=False).task.spec.n_actions == \
        arm_code.task.spec.n_actions - 1


def test_bag_decoder_errors_name_what_is_wrong() -> None:
    with pytest.raises(RecordingError, match=r"no bag decoder for domain 'mc3d'.*'arm-code'"):
        bag_decoder('mc3d')
    # A package's own decoder registers by entry point, imported on first use.
    BAG_DECODERS.register('test-missing', 'idrrl_learner.feedback_bags:NoSuchDecoder')
    BAG_DECODERS.register('test-not-callable', 'idrrl_learner.feedback_bags:MAZE_CMD')
    BAG_DECODERS.register('test-maze', 'idrrl_learner.feedback_bags:MazeDecoder')
    try:
        with pytest.raises(RecordingError, match='names nothing'):
            bag_decoder('test-missing')
        with pytest.raises(RecordingError, match='not a callable'):
            bag_decoder('test-not-callable')
        assert bag_decoder('test-maze', domain='maze-code').domain == 'maze-code'
        with pytest.raises(RecordingError, match='already registered'):
            BAG_DECODERS.register('maze', 'idrrl_learner.feedback_bags:ArmDecoder')
    finally:
        for name in ('test-missing', 'test-not-callable', 'test-maze'):
            BAG_DECODERS.unregister(name)


def test_maze_domain_of_old_and_text_bags(tmp_path) -> None:
    run, *_ = record(tmp_path)
    meta = yaml.safe_load((run.episode_path(0) / 'metadata.yaml').read_text())
    assert meta['rosbag2_bagfile_information']['custom_data']['domain'] == 'maze'
    assert maze_domain_of(meta['rosbag2_bagfile_information']['custom_data']) == 'maze'
    # A bag that names no domain (a traversal, or one written before 'maze-code').
    write_pose_episode(run, 3, stamps_ns=[1, 2], states=np.zeros((2, 3)),
                       pose_topic=MAZE_POSE, frame_id='maze')
    meta = yaml.safe_load((run.episode_path(3) / 'metadata.yaml').read_text())
    assert maze_domain_of(meta['rosbag2_bagfile_information'].get('custom_data')) == 'maze'
    assert maze_domain_of(None) == 'maze' and maze_domain_of({'domain': 'arm'}) == 'maze'


def test_maze_bag_writer_checks_domain_and_actions(tmp_path) -> None:
    run = open_run(tmp_path, 'bad')
    kw = {'stamps_ns': [0, 1, 2], 'states': np.zeros((3, 3)), 'rewards': np.zeros(2),
          'terminated': False, 'sim_episode': 1}
    with pytest.raises(RecordingError, match=r"maze-code actions must be in 0\.\.2, got 3 at "
                                             r"index 1"):
        write_maze_episode(run, 0, actions=np.array([0, 3]), domain='maze-code', **kw)
    with pytest.raises(RecordingError, match="maze domain 'maze-text' is unknown"):
        write_maze_episode(run, 0, actions=np.array([0, 1]), domain='maze-text', **kw)
    with pytest.raises(RecordingError, match="maze domain 'mc3d' is unknown"):
        MazeDecoder(domain='mc3d')


def test_annotations_resolve_through_the_bags(tmp_path) -> None:
    run, _, states, _, stamps = record(tmp_path)
    source = BagEpisodeSource(tmp_path, MazeDecoder())
    fb = HumanFeedback(maze_spec(), FeedbackConfig(variables='0,1'), source)
    a = Annotation('x1', 'run1', 0, int(stamps[10]), int(stamps[19]), -1.0, 1, 1)
    rep = fb.apply(AnnotationSet('run1', 1, (a,)))
    assert rep.accepted == 1 and rep.samples == 10
    np.testing.assert_allclose(fb.samples().states, states[10:20], atol=1e-12)
    # Read once, then served from the cache.
    fb.apply(AnnotationSet('run1', 2, (a, Annotation('x2', 'run1', 0, int(stamps[0]),
                                                     int(stamps[1]), 1.0, 1, 1))))
    assert source.reads == 1
    unknown = fb.apply(AnnotationSet('run1', 3, (Annotation('x3', 'run1', 4, 0, 1, 1.0, 1, 1),)))
    assert unknown.rejected == {'unknown_episode': 1}
    other = fb.apply(AnnotationSet('ghost', 1, (Annotation('x5', 'ghost', 0, 0, 1, 1.0, 1, 1),)))
    assert other.rejected == {'unknown_episode': 1}
    assert 'no run directory' in other.rejections[0].message


def test_unindexed_and_unclosed_bags_are_read_broken_ones_rejected(tmp_path) -> None:
    run, _, states, _, stamps = record(tmp_path)
    # An episode directory the index does not list (a recorder that crashed), whose writer
    # flushed but never closed it: what was flushed is read.
    ser = _Serializer()
    path = run.episode_path(7)
    writer = EpisodeBagWriter(path, [TopicInfo(MAZE_POSE, 'geometry_msgs/msg/PoseStamped')],
                              flush=FlushPolicy(fsync=False))
    for i in range(5):
        writer.write(MAZE_POSE, 'geometry_msgs/msg/PoseStamped', int(stamps[i]),
                     ser.pose(int(stamps[i]), *states[i]))
    writer.flush()
    writer.abort()
    source = BagEpisodeSource(tmp_path, MazeDecoder())
    ep = source('run1', 7)
    assert ep.states.shape == (5, 3) and ep.actions.tolist() == [-1] * 5
    # A corrupt bag: garbage where the MCAP should be.
    bad = run.episode_path(8)
    bad.mkdir()
    (bad / '00008_0.mcap').write_bytes(b'not an mcap file at all')
    with pytest.raises(FeedbackSourceError) as err:
        source('run1', 8)
    assert err.value.reason == 'unreadable_bag'
    fb = HumanFeedback(maze_spec(), FeedbackConfig(variables='0,1'), source)
    rep = fb.apply(AnnotationSet('run1', 1, (Annotation('y', 'run1', 8, 0, 1, 1.0, 1, 1),)))
    assert rep.rejected == {'unreadable_bag': 1}
    # A bag without the decoder's topics.
    empty = run.episode_path(9)
    with EpisodeBagWriter(empty, [TopicInfo(ifc.EPISODE_EVENTS, 'std_msgs/msg/String')],
                          flush=FlushPolicy(fsync=False)) as w:
        w.write(ifc.EPISODE_EVENTS, 'std_msgs/msg/String', 5,
                ser.string('{"event": "start"}'))
    with pytest.raises(FeedbackSourceError, match='holds no state on'):
        source('run1', 9)


def write_arm_bag(path, steps) -> None:
    """An arm episode bag of ``steps``: ``(stamp_ns, joint names, positions, velocities,
    (x, y, vx, vy), command or None)``; the odometry 1 ns and the command 2 ns after the joint
    state (log time)."""
    store = default_typestore()
    t = store.types

    def header(ns):
        return t['std_msgs/msg/Header'](t['builtin_interfaces/msg/Time'](ns // 10**9,
                                                                          ns % 10**9), 'x')

    topics = [TopicInfo.from_spec(s) for s in ifc.TOPICS]
    with EpisodeBagWriter(path, topics, flush=FlushPolicy(fsync=False)) as w:
        for ns, names, pos, vel, (x, y, vx, vy), cmd in steps:
            js = t['sensor_msgs/msg/JointState'](header(ns), list(names),
                                                 np.asarray(pos, dtype=np.float64),
                                                 np.asarray(vel, dtype=np.float64), np.zeros(0))
            vec = t['geometry_msgs/msg/Vector3']
            point = t['geometry_msgs/msg/Point'](x, y, 0.0)
            pose = t['geometry_msgs/msg/PoseWithCovariance'](
                t['geometry_msgs/msg/Pose'](point, t['geometry_msgs/msg/Quaternion'](0, 0, 0, 1)),
                np.zeros(36))
            twist = t['geometry_msgs/msg/TwistWithCovariance'](
                t['geometry_msgs/msg/Twist'](vec(vx, vy, 0), vec(0, 0, 0)), np.zeros(36))
            odom = t['nav_msgs/msg/Odometry'](header(ns), 'ball', pose, twist)
            w.write(ifc.JOINT_STATES, 'sensor_msgs/msg/JointState', ns,
                    bytes(store.serialize_cdr(js, 'sensor_msgs/msg/JointState')))
            w.write(ifc.BALL_ODOM, 'nav_msgs/msg/Odometry', ns + 1,
                    bytes(store.serialize_cdr(odom, 'nav_msgs/msg/Odometry')))
            if cmd is None:
                continue
            layout = t['std_msgs/msg/MultiArrayLayout']([], 0)
            w.write(ifc.COMMANDS, 'std_msgs/msg/Float64MultiArray', ns + 2, bytes(
                store.serialize_cdr(t['std_msgs/msg/Float64MultiArray'](
                    layout, np.asarray(cmd, dtype=np.float64)),
                    'std_msgs/msg/Float64MultiArray')))


def test_arm_bags_are_read_as_the_12_dim_state(tmp_path) -> None:
    from arm_sim.physics import JOINT_NAMES

    path = tmp_path / 'arm' / '00000'
    rng = np.random.default_rng(0)
    expected, steps = [], []
    for k in range(3):
        ns = 10**9 + k * 10**7
        pos, vel = rng.normal(size=6), rng.normal(size=6)
        cmd = np.zeros(4)
        cmd[k] = -0.5
        steps.append((ns, JOINT_NAMES, pos, vel, (0.1 * k, -0.05, 0.3, -0.2 * k), cmd))
        expected.append(np.concatenate([pos[1:5], vel[1:5], [0.1 * k, -0.05, 0.3, -0.2 * k]]))
    write_arm_bag(path, steps)
    ep = read_episode_states(path, ArmDecoder())
    np.testing.assert_allclose(ep.states, np.array(expected))
    np.testing.assert_array_equal(ep.stamps_ns, [10**9 + k * 10**7 + 1 for k in range(3)])
    # Entry k = -0.5: action 2k + 1.
    assert ep.actions.tolist() == [1, 3, 5]


@pytest.mark.parametrize('noop', [True, False])
def test_code_task_bags_are_read_as_the_9_dim_state(tmp_path, noop: bool) -> None:
    """A bag of the simulator's code task (its core's states and the commands it accepts)
    gives the code's 9 observed variables and its actions, the no-op included."""
    from arm_sim import task_code
    from arm_sim.physics import JOINT_NAMES
    from arm_sim.sim_core import SimConfig, SimCore, Snapshot, action_to_command
    from idrrl_learner.arm_tasks import arm_task

    seed, n = 3, 30
    core = SimCore(SimConfig(task='code', seed=seed, noop=noop, max_episode_steps=n))
    task = arm_task('code', noop=noop)
    actions = [10, 10, 9] if noop else [1, 9, 8]
    actions += np.random.default_rng(1).integers(task.spec.n_actions, size=n - 3).tolist()
    snaps = [o for o in core.begin() if isinstance(o, Snapshot)]
    for a in actions:
        snaps.append(next(o for o in core.step(a) if isinstance(o, Snapshot)))
    order = np.random.default_rng(2).permutation(6)  # the decoder finds joints by name
    steps = []
    for k, snap in enumerate(snaps):
        cmd = (action_to_command(actions[k], 0.5, layout=core.config.command_layout)
               if k < n else None)
        steps.append((10**9 + snap.stamp_ns, [JOINT_NAMES[i] for i in order],
                      np.asarray(snap.joint_positions_rad)[order],
                      np.asarray(snap.joint_velocities_rad_s)[order],
                      (*snap.ball_position_m, *snap.ball_velocity_m_s), cmd))
    path = tmp_path / 'code' / '00000'
    write_arm_bag(path, steps)
    ep = read_episode_states(path, ArmDecoder(task))
    assert ep.states.shape == (n + 1, 9)
    # The states of CodeArmEnv for the same seed and actions, to the bit.
    env = task_code.CodeArmEnv(task_code.CodeArmParams(noop=noop), max_episode_steps=n)
    obs, _ = env.reset(seed=seed)
    expected = [obs]
    for a in actions:
        expected.append(env.step(a)[0])
    np.testing.assert_array_equal(ep.states, np.array(expected))
    # With the no-op, the all-zero command is action 10; without it, no action.
    assert ep.actions.tolist() == actions + [-1]
    assert task.action_of_command([0.0] * 5) == (10 if noop else None)
    # The text's decoder finds no 4-entry command in a code bag (and no such state width).
    text = read_episode_states(path, ArmDecoder())
    assert text.states.shape == (n + 1, 12) and set(text.actions.tolist()) == {-1}
