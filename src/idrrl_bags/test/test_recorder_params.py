"""The recorder's parameters: every bad value, and every unknown name, is a one-line error
naming the parameter and the form expected (exit status 2 from the command line), never a
traceback; the names bringup checks a parameters file against are the declared ones."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from rclpy.context import Context
from rclpy.parameter import Parameter

from idrrl_bags import recorder_node
from idrrl_bags.errors import RecordingError
from idrrl_common.errors import ConfigError

NOT_SET = Parameter('topics', Parameter.Type.NOT_SET, None)  # what rcl makes of `topics: []`

# (override, text the one-line error must contain besides the parameter's name)
BAD_VALUES = [
    (NOT_SET, 'got an empty list'),
    (Parameter('topics', value=['/a', '/a']), 'distinct absolute topic names'),
    (Parameter('topics', value=['joint_states']), 'distinct absolute topic names'),
    (Parameter('topics', value=['/two words']), 'distinct absolute topic names'),
    (Parameter('topics', value=5), 'got 5 (an integer)'),
    (Parameter('grace_s', value=-1.0), 'in [0.0, 10.0]'),
    (Parameter('grace_s', value=1), 'with a decimal point'),
    (Parameter('grace_s', value='abc'), "got 'abc' (a string)"),
    (Parameter('grace_s', value=float('nan')), 'in [0.0, 10.0]'),
    (Parameter('flush_period_s', value=0.0), 'in [0.01, 10.0]'),
    (Parameter('quiet_s', value=1e9), 'in [0.05, 600.0]'),
    (Parameter('flush_max_messages', value=0), 'an integer in [1, 100000]'),
    (Parameter('flush_max_messages', value=1.5), 'an integer in [1, 100000]'),
    (Parameter('fsync', value='maybe'), 'true or false'),
    (Parameter('executor', value='multi'), "'single' or 'events'"),
    (Parameter('run_id', value='../x'), 'letters, digits'),
    (Parameter('bags_root', value=''), 'a non-empty directory path'),
    (Parameter('domain', value=3), 'got 3 (an integer)'),
    (Parameter('domain', value='a\nb'), 'printable'),
    (Parameter('log_time', value='wall'), "'stamp' or 'receipt'"),
    (Parameter('stamp_divergence_s', value=0.0), 'in [0.001, 86400.0]'),
]


@pytest.mark.parametrize(('override', 'expected'), BAD_VALUES,
                         ids=[f'{p.name}={p.value!r}' for p, _ in BAD_VALUES])
def test_a_bad_value_is_one_line_naming_parameter_and_form(
        context: Context, tmp_path: Path, override: Parameter, expected: str) -> None:
    overrides = [override] if override.name == 'bags_root' else [
        Parameter('bags_root', value=str(tmp_path)), override]
    with pytest.raises(RecordingError) as exc_info:
        recorder_node.RecorderNode(context=context, parameter_overrides=overrides)
    text = str(exc_info.value)
    assert '\n' not in text
    assert text.startswith(f'parameter {override.name!r} must be '), text
    assert expected in text, text
    assert not any(tmp_path.iterdir()), 'nothing is created for a bad parameter'


def test_an_unknown_name_is_an_error_with_a_suggestion(context: Context,
                                                        tmp_path: Path) -> None:
    with pytest.raises(ConfigError) as exc_info:
        recorder_node.RecorderNode(context=context, parameter_overrides=[
            Parameter('bags_root', value=str(tmp_path)), Parameter('grace', value=0.5)])
    text = str(exc_info.value)
    assert "unknown parameter 'grace' (did you mean 'grace_s'?)" in text and '\n' not in text


def test_the_good_values_are_accepted(context: Context, tmp_path: Path) -> None:
    """The boundaries of each range, and rclpy's own use_sim_time, are valid."""
    node = recorder_node.RecorderNode(context=context, parameter_overrides=[
        Parameter('bags_root', value=str(tmp_path)), Parameter('run_id', value='ok'),
        Parameter('topics', value=['/a/b', '/reward']), Parameter('grace_s', value=0.0),
        Parameter('flush_period_s', value=10.0), Parameter('quiet_s', value=0.05),
        Parameter('flush_max_messages', value=100_000), Parameter('fsync', value=False),
        Parameter('executor', value='events'), Parameter('domain', value='arm-code'),
        Parameter('log_time', value='receipt'), Parameter('stamp_divergence_s', value=0.001),
        Parameter('use_sim_time', value=True)])
    try:
        assert node.log_time_mode == 'receipt' and node.divergence_ns == 1_000_000
        assert node.executor_kind == 'events' and node.domain == 'arm-code'
    finally:
        node.destroy_node()


def test_parameter_names_is_the_declared_table() -> None:
    """idrrl-bringup checks a parameters file's recorder section against PARAMETER_NAMES."""
    assert recorder_node.PARAMETER_NAMES == tuple(p.name for p in recorder_node.PARAMETERS)


def _run(tmp_path: Path, *ros_args: str) -> subprocess.Popen[str]:
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               PYTHONPATH=os.pathsep.join(p for p in sys.path if p))
    return subprocess.Popen(
        [sys.executable, '-m', 'idrrl_bags.recorder_node', '--duration-s', '5', '--ros-args',
         '-p', f'bags_root:={tmp_path / "bags"}', *ros_args],
        env=env, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        text=True)


def test_command_line_errors_exit_2_with_one_line(tmp_path: Path) -> None:
    """From the command line and a parameters file: exit 2, one line on stderr, no traceback
    (``topics: []`` was a TypeError traceback, and the process then hung)."""
    params = tmp_path / 'params.yaml'
    params.write_text('recorder:\n  ros__parameters:\n    topics: []\n', encoding='utf-8')
    cases = {
        'topics:=[]': (['-p', 'topics:=[]'], "parameter 'topics' must be a non-empty list"),
        'params file': (['--params-file', str(params)],
                        "parameter 'topics' must be a non-empty list"),
        'grace_s:=1': (['-p', 'grace_s:=1'], "parameter 'grace_s' must be a floating-point"),
        'unknown': (['-p', 'flush_period:=0.5'],
                    "unknown parameter 'flush_period' (did you mean 'flush_period_s'?)"),
    }
    procs = {k: _run(tmp_path, *args) for k, (args, _) in cases.items()}  # in parallel
    for key, proc in procs.items():
        try:
            out, err = proc.communicate(timeout=60)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait(timeout=10)
        lines = err.strip().splitlines()
        assert proc.returncode == 2, f'{key}: exit {proc.returncode}\n{out}\n{err}'
        assert len(lines) == 1 and lines[0].startswith('recorder: '), f'{key}: {err}'
        assert cases[key][1] in lines[0], f'{key}: {err}'
    assert not (tmp_path / 'bags').exists()
