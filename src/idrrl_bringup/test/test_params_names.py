"""Unknown parameter names are errors (issue 14): for the simulator node, and in idrrl-bringup's
check of a parameters file (the learner node's own check: test_learner_node_bounds.py)."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from rclpy.context import Context
from rclpy.parameter import Parameter

from idrrl_bringup import cli, params_check
from idrrl_bringup.nodes import EXIT_CANNOT_START, LEARNER, RECORDER, SIM, BringupError
from idrrl_bringup.params_check import (
    ParamsFile,
    check_parameter_names,
    declared_parameters,
    load_params,
    parse_params,
)

REPO = Path(__file__).resolve().parents[3]


def params_file(text: str) -> ParamsFile:
    return ParamsFile(Path('p.yaml'), parse_params(textwrap.dedent(text)))


# --- the simulator node -------------------------------------------------------------------

def test_the_simulator_refuses_an_unknown_parameter_with_a_hint(context: Context) -> None:
    from arm_sim import node as arm_sim_node
    from idrrl_common.errors import ConfigError

    with pytest.raises(ConfigError, match=r"arm_sim: unknown parameter 'sede' \(did you mean "
                                          r"'seed'\?\)"):
        arm_sim_node.ArmSimNode(context=context,
                                parameter_overrides=[Parameter('sede', value=3)])


def test_the_simulator_exits_2_with_one_line_for_an_unknown_parameter() -> None:
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', PYTHONPATH=os.pathsep.join(
        [str(REPO / 'src' / 'arm_sim'), str(REPO / 'src' / 'idrrl_common'),
         os.environ.get('PYTHONPATH', '')]))
    code = 'import sys; from arm_sim.node import main; sys.exit(main(sys.argv[1:]))'
    proc = subprocess.run([sys.executable, '-c', code, '--ros-args', '-p', 'max_episode:=3'],
                          env=env, capture_output=True, text=True, timeout=120,
                          stdin=subprocess.DEVNULL, check=False)
    assert proc.returncode == 2, proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert lines == [lines[0]] and "unknown parameter 'max_episode'" in lines[0], proc.stderr
    assert "did you mean 'max_episodes'" in lines[0] and 'Traceback' not in proc.stderr


# --- idrrl-bringup ------------------------------------------------------------------------

def test_bringup_knows_every_nodes_names() -> None:
    from arm_sim.sim_core import SimConfig
    from idrrl_learner.node import parameter_table

    names = declared_parameters()
    assert names[LEARNER] == set(parameter_table())
    assert names[SIM] == set(SimConfig.parameter_names())
    assert {'bags_root', 'run_id', 'topics', 'domain'} <= names[RECORDER]


def test_the_recorder_names_are_the_ones_the_recorder_declares(context: Context,
                                                               tmp_path: Path) -> None:
    """bringup reads them from the recorder's source, without importing it: they must be what
    a real recorder node declares (else a valid file would be refused, or a typo pass)."""
    from idrrl_bags.recorder_node import RecorderNode
    from idrrl_common.params import RCLPY_NAMES

    node = RecorderNode(context=context, parameter_overrides=[
        Parameter('bags_root', value=str(tmp_path)), Parameter('run_id', value='r')])
    try:
        declared = set(node._parameters) - RCLPY_NAMES
    finally:
        node.destroy_node()
    assert params_check._recorder_parameter_names() == declared


@pytest.mark.parametrize(('text', 'expected'), [
    ("""
     learner:
       ros__parameters:
         max_episode: 3
     """, r"section 'learner': unknown parameter 'max_episode' \(did you mean 'max_episodes'"),
    ("""
     arm_sim:
       ros__parameters:
         ball_strat: middle
     """, r"section 'arm_sim': unknown parameter 'ball_strat' \(did you mean 'ball_start'"),
    ("""
     recorder:
       ros__parameters:
         bag_root: /tmp/b
     """, r"section 'recorder': unknown parameter 'bag_root' \(did you mean 'bags_root'"),
    ("""
     learner:
       ros__parameters:
         idrrl:
           q:
             alpah: 0.1
     """, r"unknown parameter 'idrrl.q.alpah' \(did you mean 'idrrl.q.alpha'"),
    ("""
     /**:
       ros__parameters:
         seed: 3
     """, r"section '/\*\*' \(it applies to every node; 'recorder' does not know it\): "
          r"unknown parameter 'seed'"),
])
def test_bringup_refuses_a_misspelt_key_with_a_hint(text: str, expected: str) -> None:
    with pytest.raises(BringupError, match=expected):
        check_parameter_names(params_file(text))


def test_bringup_accepts_the_shipped_files_and_rclpy_names() -> None:
    for path in (REPO / 'src' / 'idrrl_bringup' / 'config' / 'bringup.yaml',
                 REPO / 'src' / 'idrrl_bringup' / 'config' / 'train-arm.yaml',
                 REPO / 'tests' / 'fixtures' / 'arm_run' / 'bringup.yaml'):
        check_parameter_names(load_params(path))
    check_parameter_names(params_file("""
        /**:
          ros__parameters:
            use_sim_time: true
        learner:
          ros__parameters:
            qos_overrides./reward.subscription.depth: 10
        """))


def test_bringup_dry_run_exits_2_naming_the_key(tmp_path: Path,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / 'p.yaml'
    path.write_text('learner:\n  ros__parameters:\n    algoo: q\n')
    code = cli.main(['--params', str(path), '--dry-run', '--runs-root', str(tmp_path / 'r'),
                         '--bags-root', str(tmp_path / 'b')])
    err = capsys.readouterr().err
    assert code == EXIT_CANNOT_START
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "unknown parameter 'algoo' (did you mean 'algo'?)" in lines[0]
