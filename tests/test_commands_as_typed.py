"""The commands of the README work as typed, from a plain shell after ``source
scripts/activate`` (docs as tests): every executable of the command table is on PATH and
answers --help; the ros2 front end runs, lists and maps what it says; the README's Python
snippets run as written.

Runs after ``make build`` (make test does both); ``bash -lc`` is not used: the shell starts
without the venv or the workspace on PATH, as a user's does.
"""

from __future__ import annotations

import os
import re
import subprocess
import textwrap
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
README = (REPO / 'README.md').read_text(encoding='utf-8')
ACTIVATE = REPO / 'scripts' / 'activate'
# Executables of the README's command table (`ros2 run PKG EXE` or the bare name).
EXECUTABLES = sorted(set(re.findall(r'\| `(?:ros2 run \w+ )?(idrrl-[a-z-]+|learner|arm_sim|'
                                    r'recorder|reel)\b', README)))


def _plain_env() -> dict[str, str]:
    env = {k: v for k, v in os.environ.items()
           if k not in ('VIRTUAL_ENV', 'PYTHONPATH', 'AMENT_PREFIX_PATH', 'COLCON_PREFIX_PATH')}
    venv_bin = str(REPO / '.venv' / 'bin')
    env['PATH'] = os.pathsep.join(p for p in env.get('PATH', '').split(os.pathsep)
                                  if p and not p.startswith(venv_bin)
                                  and '/ros2_ws/install/' not in p) or '/usr/bin:/bin'
    env['QT_QPA_PLATFORM'] = 'offscreen'
    return env


def _shell(script: str, timeout: float = 120.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run(['bash', '-c', f'source {ACTIVATE} && {script}'], cwd=REPO,
                          env=_plain_env(), capture_output=True, text=True, timeout=timeout,
                          check=False)


def test_the_readme_table_names_the_executables() -> None:
    assert {'idrrl-experiment', 'idrrl-bringup', 'learner', 'reel', 'idrrl-bag',
            'idrrl-replay'} <= set(EXECUTABLES)


def test_a_plain_shell_does_not_have_them_before_activate() -> None:
    out = subprocess.run(['bash', '-c', 'command -v idrrl-bringup'], env=_plain_env(),
                         capture_output=True, text=True, check=False)
    assert out.returncode != 0, out.stdout


@pytest.mark.parametrize('exe', EXECUTABLES)
def test_each_executable_is_on_path_and_answers_help(exe: str) -> None:
    out = _shell(f'command -v {exe} && {exe} --help')
    assert out.returncode == 0, out.stderr[-1500:]
    first, rest = out.stdout.split('\n', 1)
    assert '/ros2_ws/install/' in first
    assert 'usage' in rest.lower(), rest[:300]
    assert 'Traceback' not in out.stderr


@pytest.mark.parametrize('exe', EXECUTABLES)
def test_a_mistyped_option_is_one_line_pointing_to_help(exe: str) -> None:
    out = _shell(f'{exe} --no-such-option')
    assert out.returncode == 2, (out.returncode, out.stderr[-800:])
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and 'usage:' not in out.stderr, out.stderr
    assert f'(see {exe} --help)' in lines[0]


def test_the_ros2_front_end_runs_and_maps_what_it_says() -> None:
    out = _shell('command -v ros2 && ros2 pkg executables idrrl_bags && '
                 'ros2 run idrrl_learner idrrl-experiment --list')
    assert out.returncode == 0, out.stderr[-1500:]
    assert out.stdout.startswith(str(REPO / 'scripts' / 'bin' / 'ros2'))
    assert 'idrrl_bags idrrl-bag' in out.stdout and 'fig4.10' in out.stdout
    bad = _shell('ros2 launch idrrl_learner x.launch.py')
    assert bad.returncode == 2 and "'ros2 launch' is not provided here" in bad.stderr
    missing = _shell('ros2 run arm_sim nope')
    assert missing.returncode == 2 and "no executable 'nope' in package 'arm_sim'" in \
        missing.stderr


def test_ros2_topic_list_and_echo_see_a_publisher() -> None:
    domain = str((int(os.environ.get('ROS_DOMAIN_ID', '42')) + 61) % 102)
    pub = subprocess.Popen(
        ['bash', '-c', f'source {ACTIVATE} && exec python -c "{_PUBLISHER}"'], cwd=REPO,
        env={**_plain_env(), 'ROS_DOMAIN_ID': domain}, stdout=subprocess.PIPE, text=True)
    try:
        assert pub.stdout is not None and pub.stdout.readline().strip() == 'up'
        env = f'ROS_DOMAIN_ID={domain}'
        for _ in range(3):  # discovery on a loaded machine may take longer than one wait
            listed = _shell(f'{env} ros2 topic list -t')
            if '/idrrl_cli_test' in listed.stdout:
                break
        assert '/idrrl_cli_test [std_msgs/msg/String]' in listed.stdout, listed
        echoed = _shell(f'{env} timeout 30 ros2 topic echo /idrrl_cli_test --once')
        assert echoed.returncode == 0 and "data: 'hello'" in echoed.stdout, echoed
    finally:
        pub.kill()
        pub.wait(10)


_PUBLISHER = textwrap.dedent('''\
    import rclpy, rclpy.node, std_msgs.msg
    rclpy.init()
    n = rclpy.node.Node('cli_test_pub')
    p = n.create_publisher(std_msgs.msg.String, '/idrrl_cli_test', 10)
    n.create_timer(0.1, lambda: p.publish(std_msgs.msg.String(data='hello')))
    print('up', flush=True)
    rclpy.spin(n)
    ''').replace('"', '\\"')


def _snippets() -> list[str]:
    return re.findall(r'```python\n(.*?)```', README, flags=re.S)


@pytest.mark.timeout(900)
@pytest.mark.parametrize('k', range(len(_snippets())))
def test_each_python_snippet_of_the_readme_runs(k: int, tmp_path: Path) -> None:
    code = _snippets()[k]
    out = subprocess.run(['bash', '-c', f'source {ACTIVATE} && exec python -'], cwd=tmp_path,
                         env=_plain_env(), input=code, capture_output=True, text=True,
                         timeout=600, check=False)
    assert out.returncode == 0, f'snippet {k} failed:\n{code}\n{out.stderr[-2000:]}'


def test_the_readme_lists_every_experiment_as_list_does() -> None:
    """The README's experiments table is ``idrrl-experiment --list``, row for row."""
    from idrrl_learner.experiments.cli import format_listing, listing
    table = re.findall(r'^\| `([^`]+)` \| (.*?) \| (.*) \|$',
                       README.split('### Experiments', 1)[1].split('\n## ', 1)[0], re.M)
    assert table == listing()
    out = _shell('COLUMNS=100 idrrl-experiment --list')
    assert out.returncode == 0, out.stderr
    assert out.stdout.rstrip('\n') == format_listing(width=100)
    firsts = [line for line in out.stdout.splitlines() if not line.startswith(' ')]
    assert [line.split()[0] for line in firsts] == [r[0] for r in listing()]
    # aligned: every row's figure starts in the same column, and no line is wider than asked
    assert len({line.index(r[1].split()[0], len(r[0])) for line, r in zip(firsts, listing(),
                                                                          strict=True)}) == 1
    assert max(len(line) for line in out.stdout.splitlines()) <= 100
