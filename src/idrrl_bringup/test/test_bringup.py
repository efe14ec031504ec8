"""idrrl-bringup's pure logic: the parameters file, the run plan, command lines, environment,
the exit/stop policy, the summary -- and the supervisor on tiny fake nodes (plain Python
scripts, no ROS), so that start order, output prefixes and signal escalation are covered in a
second. The real graph is tests/test_graph_e2e.py."""

from __future__ import annotations

import datetime
import json
import signal
import sys
import textwrap
from pathlib import Path
from typing import Any

import pytest
import yaml

from idrrl_bringup import cli, nodes, params_check
from idrrl_bringup.nodes import (
    LEARNER,
    NODES,
    RECORDER,
    SIM,
    BringupError,
    NodeSpec,
    escalation,
    stop_groups,
)
from idrrl_bringup.params_check import ParamsFile, load_params, parse_params
from idrrl_bringup.plan import (
    RunPlan,
    child_environment,
    make_plan,
    node_command,
    resolve_executable,
    ros_param_value,
)
from idrrl_bringup.summary import summary_lines
from idrrl_bringup.supervisor import RunPolicy, Supervisor, describe_exit
from idrrl_common import readiness

NOW = datetime.datetime(2025, 1, 31, 23, 59, 58, tzinfo=datetime.UTC)
GOOD = textwrap.dedent("""\
    arm_sim:
      ros__parameters:
        mode: lockstep
        max_episodes: 5
        position_lower_rad: [-1.0, -2.0]
    learner:
      ros__parameters:
        max_episodes: 5
        idrrl:
          q:
            alpha: 0.1
        idrrl.q.tiles.memory_size: 1024
    recorder:
      ros__parameters:
        bags_root: bags
    """)


def params(text: str = GOOD, path: str = '/p/bringup.yaml') -> ParamsFile:
    return ParamsFile(Path(path), parse_params(text, path))


def plan(text: str = GOOD, **kw: Any) -> RunPlan:
    kw.setdefault('cwd', Path('/work'))
    kw.setdefault('now', NOW)
    kw.setdefault('exists', lambda p: False)
    return make_plan(params(text), **kw)


# --- the parameters file ---------------------------------------------------------------------

def test_parse_params_flattens_nested_names() -> None:
    sections = parse_params(GOOD)
    assert set(sections) == {SIM, LEARNER, RECORDER}
    assert sections[LEARNER] == {'max_episodes': 5, 'idrrl.q.alpha': 0.1,
                                 'idrrl.q.tiles.memory_size': 1024}
    assert sections[SIM]['position_lower_rad'] == [-1.0, -2.0]


def test_parse_params_accepts_a_leading_slash_and_the_wildcard() -> None:
    text = ('/arm_sim:\n  ros__parameters: {seed: 1}\n'
            '/**:\n  ros__parameters: {use_sim_time: false}\n')
    sections = parse_params(text)
    assert sections == {SIM: {'seed': 1}, '/**': {'use_sim_time': False}}
    file = ParamsFile(Path('x'), sections)
    assert file.value(SIM, 'seed') == 1
    assert file.value(LEARNER, 'use_sim_time') is False
    assert file.value(LEARNER, 'seed') is None


def test_an_empty_parameters_section_is_allowed() -> None:
    assert parse_params('recorder:\n  ros__parameters:\n') == {RECORDER: {}}


@pytest.mark.parametrize(('text', 'match'), [
    ('arm_sim: [1, 2', 'not valid YAML'),
    ('', 'is empty'),
    ('- arm_sim\n', 'must be a mapping of node names'),
    ('arm_sm:\n  ros__parameters: {seed: 1}\n', "unknown section 'arm_sm'.*arm_sim, learner, "
                                                 'recorder'),
    ('42:\n  ros__parameters: {}\n', 'is not a node name'),
    ('arm_sim:\n  seed: 1\n', "exactly one key, 'ros__parameters'.*got \\['seed'\\]"),
    ('arm_sim:\n  ros__parameters: {}\n  extra: 1\n', 'exactly one key'),
    ('arm_sim: 3\n', 'exactly one key.*int'),
    ('arm_sim:\n  ros__parameters: [1]\n', 'must be a mapping of parameter names'),
    ('arm_sim:\n  ros__parameters: {seed: }\n', "'seed' has no value"),
    ('arm_sim:\n  ros__parameters: {a: [[1], [2]]}\n', "'a'.*plain values only"),
    ('arm_sim:\n  ros__parameters: {a: {}}\n', "'a' is an empty mapping"),
    ('arm_sim:\n  ros__parameters: {a: 2025-01-31}\n', "'a'.*YAML date.*quote it"),
    ('arm_sim:\n  ros__parameters: {}\n/arm_sim:\n  ros__parameters: {}\n', 'appears twice'),
])
def test_parse_params_rejects_with_a_clear_message(text: str, match: str) -> None:
    with pytest.raises(BringupError, match=match):
        parse_params(text, 'f.yaml')


def test_load_params_names_a_missing_file_and_a_directory(tmp_path: Path) -> None:
    with pytest.raises(BringupError, match='does not exist'):
        load_params(tmp_path / 'nope.yaml')
    with pytest.raises(BringupError, match='is a directory'):
        load_params(tmp_path)


def test_the_default_config_is_valid_and_consistent() -> None:
    path = params_check.default_params_path()
    assert path.is_file(), path
    file = load_params(path)
    assert set(file.sections) == {SIM, LEARNER, RECORDER}
    sim, learner, recorder = (file.sections[n] for n in (SIM, LEARNER, RECORDER))
    assert sim['mode'] == 'lockstep'
    assert sim['max_episodes'] == learner['max_episodes'] == 5
    assert learner['shutdown_when_done'] is True
    assert sim['max_episode_steps'] <= 1000  # short episodes: a run takes seconds
    # The recorder's grace must outlast the simulator's re-publication of its first state.
    assert recorder['grace_s'] > sim['lockstep_republish_s']
    # Bringup owns these (the same run id for both, command_subscribers 2).
    assert 'run_id' not in learner and 'run_id' not in recorder
    assert 'command_subscribers' not in learner


def test_the_default_config_is_shipped_by_setup_py() -> None:
    setup_py = Path(cli.__file__).resolve().parents[1] / 'setup.py'
    text = setup_py.read_text(encoding='utf-8')
    assert "'config/bringup.yaml'" in text
    assert "'idrrl-bringup = idrrl_bringup.cli:main'" in text


# --- command lines and values ----------------------------------------------------------------

@pytest.mark.parametrize(('value', 'expected'), [
    (True, 'true'), (False, 'false'), (3, '3'), (-1, '-1'), (1.0, '1.0'), (0.25, '0.25'),
    (1e-05, '1.0e-05'), (1e20, '1.0e+20'), (2.5e-07, '2.5e-07'), ('demo', "'demo'"),
    ('123', "'123'"), ('true', "'true'"), ("it's", "'it''s'"), (Path('/a b/c'), "'/a b/c'"),
])
def test_ros_param_value_is_yaml_of_the_right_type(value: Any, expected: str) -> None:
    assert ros_param_value(value) == expected
    assert yaml.safe_load(expected) == (str(value) if isinstance(value, Path) else value)


@pytest.mark.parametrize('value', [float('nan'), float('inf'), None, [1, 2]])
def test_ros_param_value_refuses_what_rcl_cannot_take(value: Any) -> None:
    with pytest.raises(BringupError, match='cannot pass'):
        ros_param_value(value)


def test_node_command_puts_overrides_after_the_file() -> None:
    argv = node_command('/i/lib/idrrl_bags/recorder', '/p.yaml', {'run_id': 'r1', 'fsync': False})
    assert argv == ['/i/lib/idrrl_bags/recorder', '--ros-args', '--params-file', '/p.yaml',
                    '-p', "run_id:='r1'", '-p', 'fsync:=false']
    assert node_command('x', 'p') == ['x', '--ros-args', '--params-file', 'p']


def test_rcl_reads_the_overrides_over_the_file(tmp_path: Path) -> None:
    """The quoting and the precedence, checked by rcl itself (a node in its own context)."""
    rclpy = pytest.importorskip('rclpy')
    from rclpy.context import Context
    from rclpy.node import Node

    file = tmp_path / 'p.yaml'
    file.write_text('recorder:\n  ros__parameters:\n    run_id: from_file\n    count: 1\n')
    argv = node_command('recorder', file, {'run_id': '0123', 'count': 7, 'rate': 1e-05})
    context = Context()
    rclpy.init(args=argv, context=context)
    try:
        node = Node('recorder', context=context, start_parameter_services=False,
                    enable_rosout=False)
        try:
            assert node.declare_parameter('run_id', '').value == '0123'
            assert node.declare_parameter('count', 0).value == 7
            assert node.declare_parameter('rate', 0.5).value == 1e-05
        finally:
            node.destroy_node()
    finally:
        rclpy.shutdown(context=context)


# --- the run plan ----------------------------------------------------------------------------

def test_plan_defaults_run_id_roots_and_overrides() -> None:
    p = plan()
    assert p.run_id == '20250131T235958Z'
    assert p.runs_root == Path('/work/runs') and p.bags_root == Path('/work/bags')
    assert p.run_dir == Path('/work/runs/20250131T235958Z')
    assert p.episodes_csv == p.run_dir / 'episodes.csv'
    assert p.bag_dir == Path('/work/bags/20250131T235958Z')
    assert p.overrides[RECORDER] == {'run_id': p.run_id, 'bags_root': '/work/bags'}
    assert p.overrides[SIM] == {'start_subscribers': 1}
    assert p.overrides[LEARNER] == {'run_id': p.run_id, 'runs_root': '/work/runs',
                                    'command_subscribers': 2,
                                    'feedback.bags_root': '/work/bags'}
    assert p.warnings == ()


def edited(**sections: dict[str, Any]) -> str:
    """GOOD with parameters set (None deletes) per section, as YAML text."""
    doc = yaml.safe_load(GOOD)
    for section, values in sections.items():
        params = doc.setdefault(section, {'ros__parameters': {}})['ros__parameters']
        for name, value in values.items():
            if value is None:
                params.pop(name, None)
            else:
                params[name] = value
    return yaml.safe_dump(doc)


def test_plan_options_win_over_the_file() -> None:
    text = edited(recorder={'bags_root': '/data/bags', 'run_id': 'file_id'})
    p = plan(text, run_id='cli', runs_root='r', bags_root='/b', episodes=3)
    assert p.run_id == 'cli' and p.runs_root == Path('/work/r') and p.bags_root == Path('/b')
    assert p.overrides[SIM] == {'max_episodes': 3, 'start_subscribers': 1}
    assert p.overrides[LEARNER]['max_episodes'] == 3
    assert p.overrides[RECORDER]['run_id'] == p.overrides[LEARNER]['run_id'] == 'cli'
    # Without options the file's values are the defaults.
    p = plan(text)
    assert p.run_id == 'file_id' and p.bags_root == Path('/data/bags')
    assert p.overrides[LEARNER]['run_id'] == 'file_id'


def test_plan_refuses_different_run_ids_in_the_file() -> None:
    text = edited(learner={'run_id': 'a'}, recorder={'run_id': 'b'})
    with pytest.raises(BringupError, match="learner.run_id 'a' and recorder.run_id 'b' differ"):
        plan(text)
    assert plan(text, run_id='c').run_id == 'c'
    assert plan(edited(learner={'run_id': 'a'}, recorder={'run_id': 'a'})).run_id == 'a'


def test_one_arm_task_for_the_three_nodes() -> None:
    """--task, or the file's simulator or learner task, reaches all three nodes; the recorder
    tags the code task's bags; a file whose nodes disagree is refused, naming both."""
    assert 'task' not in plan(GOOD).overrides[SIM]  # nothing said: nodes' defaults
    code = plan(GOOD, task='code').overrides
    assert code[SIM]['task'] == code[LEARNER]['task'] == 'code'
    assert code[RECORDER]['domain'] == 'arm-code'
    from_sim = plan(edited(arm_sim={'task': 'code', 'noop': False})).overrides
    assert from_sim[LEARNER]['task'] == 'code' and from_sim[LEARNER]['noop'] is False
    text = plan(GOOD, task='text').overrides
    assert text[LEARNER]['task'] == 'text' and 'domain' not in text[RECORDER]
    with pytest.raises(BringupError, match="arm_sim.task 'code' and learner.task 'text'"):
        plan(edited(arm_sim={'task': 'code'}, learner={'task': 'text'}))
    assert plan(edited(arm_sim={'task': 'code'}, learner={'task': 'text'}),
                task='code').overrides[LEARNER]['task'] == 'code'
    with pytest.raises(BringupError, match='arm_sim.noop True and learner.noop False'):
        plan(edited(arm_sim={'noop': True}, learner={'noop': False}), task='code')
    with pytest.raises(BringupError, match="recorder.domain 'maze'"):
        plan(edited(recorder={'domain': 'maze'}), task='code')
    with pytest.raises(BringupError, match="--task 'gym'"):
        plan(GOOD, task='gym')


def test_plan_keeps_an_explicit_command_subscribers() -> None:
    assert 'command_subscribers' not in plan(
        edited(learner={'command_subscribers': 1})).overrides[LEARNER]


def test_the_learner_resolves_feedback_against_the_recorded_bags() -> None:
    assert plan(GOOD, bags_root='/data/b').overrides[LEARNER]['feedback.bags_root'] == '/data/b'
    # The file's own choice (flat or nested) is kept.
    for learner in ({'feedback.bags_root': '/elsewhere'}, {'feedback': {'bags_root': '/x'}}):
        assert 'feedback.bags_root' not in plan(edited(learner=learner)).overrides[LEARNER]


def test_plan_keeps_an_explicit_start_subscribers() -> None:
    assert 'start_subscribers' not in plan(
        edited(arm_sim={'start_subscribers': 0})).overrides[SIM]


def test_the_start_topics_are_those_the_simulator_counts() -> None:
    sim_node = pytest.importorskip('arm_sim.node')
    assert nodes.SIM_START_TOPICS == sim_node.START_TOPICS


def test_plan_holds_the_first_episode_only_for_a_recorder_of_the_start_topics() -> None:
    # The simulator counts subscriptions on these topics: one the recorder leaves out would
    # never be matched, and the simulator would wait for ever.
    recorded = list(nodes.SIM_START_TOPICS)
    assert plan(edited(recorder={'topics': [*recorded, '/other']})).overrides[SIM] == {
        'start_subscribers': 1}
    assert plan(edited(recorder={'topics': recorded[1:]})).overrides[SIM] == {}


@pytest.mark.parametrize('run_id', ['', '-x', 'a/b', 'a b', '..', 'x' * 129])
def test_plan_refuses_a_bad_run_id(run_id: str) -> None:
    with pytest.raises(BringupError, match='run id must be'):
        plan(run_id=run_id)


def test_plan_refuses_negative_episodes() -> None:
    with pytest.raises(BringupError, match='--episodes -1'):
        plan(episodes=-1)


def test_plan_refuses_an_existing_run_and_a_missing_resume() -> None:
    with pytest.raises(BringupError, match='exists already'):
        plan(exists=lambda p: True)
    resume = edited(learner={'resume': True})
    with pytest.raises(BringupError, match='resume is true but .* does not exist'):
        plan(resume, run_id='old')
    assert plan(resume, run_id='old', exists=lambda p: True).run_id == 'old'


def test_plan_refuses_a_wrongly_typed_root() -> None:
    with pytest.raises(BringupError, match='recorder.bags_root = 3 must be a str'):
        plan(edited(recorder={'bags_root': 3}))


@pytest.mark.parametrize(('sections', 'warning'), [
    ({'arm_sim': {'max_episodes': 2}}, 'cannot finish'),
    ({'learner': {'max_episodes': 0}}, 'unlimited'),
    ({'learner': {'max_episodes': None}}, 'unlimited'),
    ({'learner': {'shutdown_when_done': False}}, 'shutdown_when_done is false'),
])
def test_plan_warns_about_a_run_that_cannot_end(sections: dict[str, Any], warning: str) -> None:
    warnings = plan(edited(**sections)).warnings
    assert len(warnings) == 1 and warning in warnings[0], warnings


def test_seed_sets_the_simulators_and_the_learners_seed() -> None:
    overrides = plan(edited(arm_sim={'seed': 5}, learner={'seed': 6}), seed=9).overrides
    assert overrides['arm_sim']['seed'] == 9 and overrides['learner']['seed'] == 9
    assert 'seed' not in plan().overrides['learner']      # the file's seed otherwise
    with pytest.raises(BringupError, match='--seed -1 is invalid'):
        plan(seed=-1)


def test_episodes_override_silences_the_mismatch_warning() -> None:
    assert plan(edited(arm_sim={'max_episodes': 2}), episodes=4).warnings == ()


# --- environment -----------------------------------------------------------------------------

@pytest.mark.parametrize('value', [None, '', '  '])
def test_environment_defaults_to_localhost(value: str | None) -> None:
    environ = {'PATH': '/bin'} if value is None else {'PATH': '/bin',
                                                      'ROS_AUTOMATIC_DISCOVERY_RANGE': value}
    env, warnings = child_environment(environ)
    assert env['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST'
    assert env['PATH'] == '/bin' and env['PYTHONUNBUFFERED'] == '1'
    assert warnings == []
    assert 'ROS_AUTOMATIC_DISCOVERY_RANGE' not in environ or value is not None


def test_environment_keeps_the_users_choice_and_warns_about_subnet() -> None:
    env, warnings = child_environment({'ROS_AUTOMATIC_DISCOVERY_RANGE': 'OFF'})
    assert env['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'OFF' and warnings == []
    env, warnings = child_environment({'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SUBNET'})
    assert env['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'SUBNET'
    assert len(warnings) == 1 and 'SUBNET' in warnings[0]


def test_environment_domain_id() -> None:
    env, _ = child_environment({'ROS_DOMAIN_ID': '5'})
    assert env['ROS_DOMAIN_ID'] == '5'
    env, warnings = child_environment({'ROS_DOMAIN_ID': '5'}, 31)
    assert env['ROS_DOMAIN_ID'] == '31' and warnings == []
    _, warnings = child_environment({}, 200)
    assert 'may collide' in warnings[0]
    with pytest.raises(BringupError, match='--domain-id 233'):
        child_environment({}, 233)


def test_resolve_executable_names_an_unknown_package() -> None:
    pytest.importorskip('ament_index_python')
    with pytest.raises(BringupError, match="'no_such_pkg_xyz' is not in the ament index"):
        resolve_executable('no_such_pkg_xyz', 'x')


# --- the nodes and the stop order -------------------------------------------------------------

def test_start_order_and_conditions() -> None:
    assert [n.name for n in NODES] == [RECORDER, SIM, LEARNER]
    assert [(n.package, n.executable) for n in NODES] == [
        ('idrrl_bags', 'recorder'), ('arm_sim', 'arm_sim'), ('idrrl_learner', 'learner')]
    assert NODES[0].start_after == ()
    assert [c.node for c in NODES[1].start_after] == [RECORDER]
    assert [c.node for c in NODES[2].start_after] == [SIM, RECORDER]


# Readiness used to be read from the nodes' log lines (regexes); it is now the explicit
# contract of idrrl_common.readiness (a notification pipe per child). These two tests replace
# the regex and source-text checks of the log lines: the conditions name contract states, and
# the supervisor orders the start by them and by nothing the node prints (the fakes below).
def test_start_and_finish_conditions_are_readiness_states() -> None:
    assert (nodes.RECORDER_SUBSCRIBED.node, nodes.RECORDER_SUBSCRIBED.state) == (
        RECORDER, readiness.SUBSCRIBED)
    assert (nodes.SIM_PUBLISHING.node, nodes.SIM_PUBLISHING.state) == (
        SIM, readiness.PUBLISHING)
    assert (nodes.RECORDER_RECEIVING.node, nodes.RECORDER_RECEIVING.state) == (
        RECORDER, readiness.RECEIVING)
    assert NODES[1].finishing == nodes.SIM_FINISHING
    assert NODES[2].finishing == nodes.LEARNER_FINISHING
    for spec in NODES:
        for cond in (*spec.start_after, *([spec.finishing] if spec.finishing else [])):
            assert cond.state in readiness.STATES
    assert nodes.SIM_FINISHING.state == nodes.LEARNER_FINISHING.state == readiness.STOPPING


def test_the_nodes_report_their_states_where_they_logged_them() -> None:
    """Each state is reported next to the log line bringup used to wait for (the behaviour of
    the real nodes is tests/test_graph_e2e.py and test_readiness_nodes.py)."""
    src = Path(cli.__file__).resolve().parents[2]
    candidates = [src / 'idrrl_bags' / 'idrrl_bags' / 'recorder_node.py',
                  src / 'arm_sim' / 'arm_sim' / 'recorder_node.py']
    recorder = next((p for p in candidates if p.is_file()), None)
    sim = src / 'arm_sim' / 'arm_sim' / 'node.py'
    if recorder is None or not sim.is_file():
        pytest.skip('the node sources are not next to idrrl_bringup')
    rec_text, sim_text = recorder.read_text('utf-8'), sim.read_text('utf-8')
    assert "               else ''))\n        notify(SUBSCRIBED)" in rec_text
    assert "f'-> {path}')\n        notify(RECEIVING)" in rec_text
    assert "else 'no markers'))\n        notify(PUBLISHING)" in sim_text
    assert ("; idling'))\n        if self.config.shutdown_when_done:\n"
            "            notify(STOPPING)") in sim_text
    learner_text = (src / 'idrrl_learner' / 'idrrl_learner' / 'node.py').read_text('utf-8')
    assert ("episodes done): {what}')\n        if self.shutdown_when_done:\n"
            "            notify(STOPPING)") in learner_text


def test_stop_groups_stop_the_recorder_last() -> None:
    assert stop_groups() == [(LEARNER, SIM), (RECORDER,)]
    assert stop_groups([NodeSpec('a', 'p', 'a')]) == [('a',)]


def test_escalation_is_sigint_sigterm_sigkill() -> None:
    steps = escalation(7.0)
    assert [s.signum for s in steps] == [signal.SIGINT, signal.SIGTERM, signal.SIGKILL]
    assert steps[0].timeout_s == 7.0


@pytest.mark.parametrize(('code', 'text'), [
    (0, 'exit status 0'), (2, 'exit status 2'), (-9, 'signal SIGKILL'), (-2, 'signal SIGINT')])
def test_describe_exit(code: int, text: str) -> None:
    assert describe_exit(code) == text


# --- the run policy --------------------------------------------------------------------------

def test_policy_learner_done_completes_the_run() -> None:
    p = RunPolicy()
    p.exited(LEARNER, 0, 1.0)
    assert p.complete and p.stopping and not p.failures
    assert 'learner finished' in p.stop_reason
    assert p.needs_settle()  # the simulator is still up
    p.signalled(SIM, signal.SIGINT)
    p.exited(SIM, 0, 2.0)
    p.signalled(RECORDER, signal.SIGINT)
    p.exited(RECORDER, 0, 3.0)
    assert p.exit_code == 0 and not p.needs_settle()


def test_policy_sim_done_first_then_learner() -> None:
    p = RunPolicy(sim_done_grace_s=10.0)
    p.exited(SIM, 0, 1.0)
    assert not p.stopping
    p.tick(10.9)
    assert not p.stopping
    p.exited(LEARNER, 0, 10.95)
    assert p.complete and p.exit_code == 0 and not p.needs_settle()


def test_policy_learner_that_never_finishes_after_the_sim_fails() -> None:
    p = RunPolicy(sim_done_grace_s=10.0)
    p.exited(SIM, 0, 1.0)
    p.tick(11.0)
    assert p.stopping and p.exit_code == 1
    assert 'did not finish within 10 s' in p.failures[0]


@pytest.mark.parametrize(('name', 'code', 'match'), [
    (SIM, 2, 'arm_sim exited unexpectedly \\(exit status 2\\)'),
    (LEARNER, 1, 'learner exited unexpectedly \\(exit status 1\\)'),
    (LEARNER, -11, 'learner exited unexpectedly \\(signal SIGSEGV\\)'),
    (RECORDER, 0, 'recorder stopped during the run \\(exit status 0\\)'),
    (RECORDER, 2, 'recorder stopped during the run'),
])
def test_policy_an_unexpected_exit_fails_naming_the_node(name: str, code: int,
                                                         match: str) -> None:
    p = RunPolicy()
    p.exited(name, code, 1.0)
    assert p.stopping and not p.complete and p.exit_code == 1
    assert len(p.failures) == 1
    import re
    assert re.search(match, p.failures[0]), p.failures


def test_policy_interrupt_with_clean_stops_exits_0() -> None:
    p = RunPolicy()
    p.interrupted(signal.SIGINT)
    p.interrupted(signal.SIGTERM)  # the first one is the reason
    assert p.stopping and p.interrupted_by == signal.SIGINT and 'SIGINT' in p.stop_reason
    for name in (LEARNER, SIM, RECORDER):
        p.signalled(name, signal.SIGINT)
        p.exited(name, 0, 1.0)
    assert p.exit_code == 0 and not p.complete and not p.needs_settle()


def test_policy_a_node_that_had_to_be_killed_is_a_failure() -> None:
    p = RunPolicy()
    p.interrupted(signal.SIGINT)
    p.signalled(RECORDER, signal.SIGKILL)
    p.exited(RECORDER, -9, 1.0)
    assert p.exit_code == 1
    assert 'recorder did not stop cleanly after SIGKILL (signal SIGKILL)' in p.failures[0]


def test_policy_an_exit_while_stopping_counts_only_if_unclean() -> None:
    p = RunPolicy()
    p.exited(LEARNER, 0, 1.0)
    p.exited(SIM, 0, 1.1)  # on its own (shutdown_when_done): fine
    assert p.exit_code == 0
    p.exited(RECORDER, 3, 1.2)
    assert p.exit_code == 1 and 'recorder exited unexpectedly' in p.failures[0]


# --- the summary -----------------------------------------------------------------------------

def test_summary_lines_report_what_exists(tmp_path: Path) -> None:
    p = plan(run_id='r1', cwd=tmp_path)
    lines = summary_lines(p, tmp_path)
    text = '\n'.join(lines)
    assert 'run directory:  runs/r1  (not created)' in text
    assert 'learning curve: runs/r1/episodes.csv  (missing)' in text
    assert 'bags:           bags/r1  (not created)' in text
    assert 'ros2 run reel_annotator reel bags/r1' in text

    p.run_dir.mkdir(parents=True)
    p.episodes_csv.write_text('episode,segment\n0,0\n1,0\n', encoding='utf-8')
    for name in ('00000', '00001'):
        (p.bag_dir / name).mkdir(parents=True)
    (p.bag_dir / '00000' / 'metadata.yaml').write_text('x')
    (p.bag_dir / 'index.json').write_text('{"episodes": [{"number": 0}]}')
    text = '\n'.join(summary_lines(p, tmp_path, reel=Path('/i/lib/reel_annotator/reel')))
    assert 'runs/r1  (' not in text
    assert '(2 episode row(s))' in text
    assert '2 episode bag(s), 1 in index.json; NOT closed (no metadata.yaml): 00001' in text
    assert '/i/lib/reel_annotator/reel bags/r1' in text
    # Installed by this checkout's workspace: the commands that work from a plain shell.
    repo = tmp_path / 'repo'
    (repo / 'scripts').mkdir(parents=True)
    (repo / 'scripts' / 'activate').write_text('')
    reel = repo / 'ros2_ws' / 'install' / 'reel_annotator' / 'lib' / 'reel_annotator' / 'reel'
    text = '\n'.join(summary_lines(p, tmp_path, reel=reel))
    assert '(in repo: make reel RUN=bags/r1, or source scripts/activate, then reel bags/r1)' \
        in text


# --- main() without processes ----------------------------------------------------------------

def test_main_fails_fast_with_exit_2_on_a_bad_params_file(tmp_path: Path,
                                                        capsys: pytest.CaptureFixture[str]
                                                        ) -> None:
    bad = tmp_path / 'bad.yaml'
    bad.write_text('simulator:\n  ros__parameters: {}\n')
    assert cli.main(['--params', str(bad), '--runs-root', str(tmp_path / 'runs')]) == 2
    err = capsys.readouterr().err
    assert err.startswith('idrrl-bringup: error: ')
    assert "unknown section 'simulator'" in err
    assert not (tmp_path / 'runs').exists()


def test_main_rejects_bad_options(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        cli.main(['--episodes', '-3'])
    assert exc.value.code == 2
    assert 'expected an integer >= 0' in capsys.readouterr().err


def test_main_dry_run_prints_the_commands(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    try:
        for node in NODES:
            resolve_executable(node.package, node.executable)
    except BringupError as err:
        pytest.skip(f'workspace not built/sourced: {err}')
    monkeypatch.chdir(tmp_path)
    assert cli.main(['--dry-run', '--run-id', 'dry', '--episodes', '2',
                         '--domain-id', '77']) == 0
    out = capsys.readouterr().out
    lines = [line for line in out.splitlines() if '--ros-args' in line]
    assert len(lines) == 3
    assert lines[0].split()[0].endswith('/lib/idrrl_bags/recorder')
    assert lines[2].split()[0].endswith('/lib/idrrl_learner/learner')
    assert "run_id:='\"'\"'dry'\"'\"''" in lines[0] and 'max_episodes:=2' in lines[1]
    assert 'ROS_DOMAIN_ID 77' in out
    assert not (tmp_path / 'runs').exists() and not (tmp_path / 'bags').exists()


# --- the supervisor on fake nodes (no ROS) ----------------------------------------------------

# The fakes speak the readiness contract (idrrl_common.readiness) on the wire, without
# importing it: one 'STATE\n' line per state on the descriptor named by IDRRL_NOTIFY_FD.
FAKE_HEAD = (f'#!{sys.executable}\nimport os, signal, sys, time\n'
             'def notify(state):\n'
             f'    fd = int(os.environ[{readiness.NOTIFY_ENV!r}])\n'
             '    os.write(fd, (state + "\\n").encode())\n')
# A node that logs its line(s) and reports its state(s), then runs until SIGINT and exits 0
# (like the real ones).
FAKE_SERVICE = FAKE_HEAD + textwrap.dedent("""\
    stop = []
    signal.signal(signal.SIGINT, lambda *a: stop.append(1))
    for line in {lines!r}:
        print(line, flush=True)
    for state in {states!r}:
        notify(state)
    while not stop:
        time.sleep(0.01)
    print('bye', flush=True)
    """)
FAKE_STUBBORN = FAKE_HEAD + textwrap.dedent("""\
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    print('recording 6 topic(s) into x', flush=True)
    notify('subscribed')
    print('episode 0 (sim episode 1) -> x', flush=True)
    notify('receiving')
    time.sleep(60)
    """)
RECORDER_READY = FAKE_SERVICE.format(
    lines=['recording 6 topic(s) into x', 'episode 0 (sim episode 1) -> x'],
    states=[readiness.SUBSCRIBED, readiness.RECEIVING])
SIM_READY = FAKE_SERVICE.format(lines=['lockstep ...; commands on /c'],
                                states=[readiness.PUBLISHING])
FAKE_EXIT = FAKE_HEAD + 'time.sleep({delay})\nprint("done", flush=True)\nsys.exit({code})\n'


def fake(tmp_path: Path, name: str, text: str) -> Path:
    path = tmp_path / name
    path.write_text(text, encoding='utf-8')
    path.chmod(0o755)
    return path


class Lines:
    def __init__(self) -> None:
        self.text = ''

    def write(self, s: str) -> int:
        self.text += s
        return len(s)

    def flush(self) -> None:
        pass


def supervise(tmp_path: Path, recorder: str, sim: str, learner: str,
              **kw: Any) -> tuple[int, Supervisor, str]:
    exes = {RECORDER: fake(tmp_path, 'recorder', recorder), SIM: fake(tmp_path, 'sim', sim),
            LEARNER: fake(tmp_path, 'learner', learner)}
    p = plan(run_id='fake', cwd=tmp_path)
    out = Lines()
    sup = Supervisor(p, exes, {'PATH': '/usr/bin:/bin'}, out=out, err=out,  # type: ignore[arg-type]
                     **kw)
    code = sup.run()
    return code, sup, out.text


def test_supervisor_runs_a_completed_run(tmp_path: Path) -> None:
    code, sup, text = supervise(tmp_path, RECORDER_READY, SIM_READY,
                                FAKE_EXIT.format(delay=0.2, code=0),
                                ready_timeout_s=20.0)
    assert code == 0, text
    assert sup.policy.complete and sup.policy.exits == {LEARNER: 0, SIM: 0, RECORDER: 0}
    # Start order, prefixes, the recorder stopped last.
    order = [text.index(f'starting {n}:') for n in (RECORDER, SIM, LEARNER)]
    assert order == sorted(order)
    assert text.index('[recorder] episode 0 (sim episode 1) -> x') < text.index(
        'starting learner:')
    assert '[learner] done' in text and '[arm_sim] bye' in text and '[recorder] bye' in text
    assert text.index('sent SIGINT to arm_sim') < text.index('sent SIGINT to recorder')


def test_supervisor_names_a_node_that_fails_during_start(tmp_path: Path) -> None:
    recorder = FAKE_SERVICE.format(lines=['recording 6 topic(s) into x'],
                                   states=[readiness.SUBSCRIBED])
    code, sup, text = supervise(tmp_path, recorder, FAKE_EXIT.format(delay=0.1, code=2),
                                FAKE_EXIT.format(delay=0, code=0), ready_timeout_s=20.0)
    assert code == 1
    assert sup.policy.failures == ['arm_sim exited unexpectedly (exit status 2)']
    assert 'starting learner' not in text  # never started
    assert sup.policy.exits[RECORDER] == 0


def test_supervisor_escalates_to_sigterm(tmp_path: Path) -> None:
    code, sup, text = supervise(tmp_path, FAKE_STUBBORN, SIM_READY, FAKE_EXIT.format(delay=0.1,
                                                                                code=0),
                                ready_timeout_s=20.0, stop_timeout_s=0.5)
    assert code == 1
    assert sup.policy.exits[RECORDER] == -signal.SIGTERM
    assert 'recorder did not stop cleanly after SIGTERM (signal SIGTERM)' in sup.policy.failures
    assert 'sent SIGTERM to recorder' in text


def test_supervisor_does_not_wait_forever_for_a_silent_node(tmp_path: Path) -> None:
    silent = FAKE_SERVICE.format(lines=[], states=[])
    code, sup, text = supervise(tmp_path, silent, silent, FAKE_EXIT.format(delay=0, code=0),
                                ready_timeout_s=0.3)
    assert code == 0, text
    assert 'recorder did not report subscribed to the topics within 0.3 s' in text
    assert sup.policy.complete


def test_supervisor_does_not_read_readiness_from_log_text(tmp_path: Path) -> None:
    """The old ready lines without the notifications do not count (nor does text that looks
    like a state on stdout); an unknown state on the pipe is ignored."""
    recorder = FAKE_SERVICE.format(
        lines=['recording 6 topic(s) into x', 'episode 0 (sim episode 1) -> x', 'subscribed',
               'receiving'], states=['ready', 'SUBSCRIBED'])
    sim = FAKE_SERVICE.format(lines=['lockstep ...; commands on /c', 'publishing'], states=[])
    code, sup, text = supervise(tmp_path, recorder, sim, FAKE_EXIT.format(delay=0, code=0),
                                ready_timeout_s=0.3)
    assert code == 0, text
    for warning in ('recorder did not report subscribed to the topics within 0.3 s',
                    'arm_sim did not report publishing within 0.3 s',
                    "recorder did not report recording the simulator's first episode"):
        assert warning in text
    assert not sup.seen
    assert sup.children[RECORDER].states == set()


def test_supervisor_waits_for_the_notification_not_the_log_line(tmp_path: Path) -> None:
    """A recorder that reports 'subscribed' 0.5 s after logging it: the simulator starts after
    the notification."""
    recorder = FAKE_HEAD + textwrap.dedent("""\
        stop = []
        signal.signal(signal.SIGINT, lambda *a: stop.append(1))
        print('recording 6 topic(s) into x', flush=True)
        time.sleep(0.5)
        print('now notifying', flush=True)
        notify('subscribed')
        notify('receiving')
        while not stop:
            time.sleep(0.01)
        """)
    code, sup, text = supervise(tmp_path, recorder, SIM_READY,
                                FAKE_EXIT.format(delay=0, code=0), ready_timeout_s=20.0)
    assert code == 0, text
    assert text.index('[recorder] now notifying') < text.index('starting arm_sim:')
    assert sup.children[RECORDER].states == {readiness.SUBSCRIBED, readiness.RECEIVING}
    assert sup.children[SIM].states == {readiness.PUBLISHING}
    assert 'did not report' not in text


def test_supervisor_lets_a_finishing_node_end_by_itself(tmp_path: Path) -> None:
    # Like arm_sim with shutdown_when_done: announces its end, takes a while, exits 0; a SIGINT
    # meanwhile would kill it (default handler), which the supervisor must not send.
    sim = FAKE_HEAD + textwrap.dedent("""\
        signal.signal(signal.SIGINT, signal.SIG_DFL)
        print('lockstep; commands on /c', flush=True)
        notify('publishing')
        time.sleep(0.3)
        print('max_episodes = 3 episodes ended; shutting down', flush=True)
        notify('stopping')
        time.sleep(2.0)
        """)
    code, sup, text = supervise(tmp_path, RECORDER_READY, sim, FAKE_EXIT.format(delay=0.4, code=0),
                                ready_timeout_s=20.0)
    assert code == 0, text
    assert sup.policy.exits[SIM] == 0
    assert 'waiting for arm_sim to finish shutting down' in text
    assert 'sent SIGINT to arm_sim' not in text and 'sent SIGINT to recorder' in text


def test_bringup_resumes_the_simulator_after_the_committed_episodes(tmp_path: Path) -> None:
    run = tmp_path / 'runs' / 'r'
    run.mkdir(parents=True)
    (run / 'learner.json').write_text(json.dumps({'episodes_done': 7}))
    text = 'learner:\n  ros__parameters:\n    resume: true\n    run_id: r\n'
    params = ParamsFile(tmp_path / 'p.yaml', parse_params(text))
    plan = make_plan(params, runs_root=tmp_path / 'runs', cwd=tmp_path)
    assert plan.overrides[SIM]['first_episode'] == 8
    # A new run starts at 1 (the node's default: nothing passed).
    new = ParamsFile(tmp_path / 'p.yaml', parse_params(
        'learner:\n  ros__parameters:\n    run_id: other\n'))
    assert 'first_episode' not in make_plan(new, runs_root=tmp_path / 'runs',
                                            cwd=tmp_path).overrides[SIM]
    # A run record that cannot be read: a warning, the learner refuses the run itself.
    (run / 'learner.json').write_text('{not json')
    plan = make_plan(params, runs_root=tmp_path / 'runs', cwd=tmp_path)
    assert 'first_episode' not in plan.overrides[SIM]
    assert any('cannot read the episodes done' in w for w in plan.warnings)
