"""No DDS packet leaves the machine by default: each executable, started directly (as
``ros2 run`` or the installed console script would, without scripts/ws-env.sh or
idrrl-bringup setting anything), runs inside a private network namespace whose only
non-loopback interface is a veth pair; an AF_PACKET socket on the veth counts the RTPS packets
that go out (tests/netns/capture_rtps.py). The machine's real interfaces are never involved.

A control run with ``ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET`` must see RTPS multicast on the
veth, so a capture that sees nothing cannot pass the test by being blind. Needs root (for the
namespace) and ``unshare`` and ``ip``: skipped with the reason otherwise.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
PROBE = Path(__file__).resolve().parent / 'netns' / 'capture_rtps.py'
FIXTURE_BAGS = Path(__file__).resolve().parent / 'fixtures' / 'arm_run' / 'bags' / 'fixture'
SECONDS = 6.0
DISCOVERY_ENV = 'ROS_AUTOMATIC_DISCOVERY_RANGE'


def _why_not() -> str | None:
    if not hasattr(os, 'geteuid') or os.geteuid() != 0:
        return 'needs root for a private network namespace (unshare -n)'
    for tool in ('unshare', 'ip'):
        if shutil.which(tool) is None:
            return f'needs {tool}'
    probe = subprocess.run(['unshare', '-n', 'true'], capture_output=True, timeout=10,
                           check=False)
    if probe.returncode != 0:
        return f'unshare -n fails here: {probe.stderr.decode(errors="replace").strip()}'
    return None


pytestmark = pytest.mark.skipif(_why_not() is not None, reason=_why_not() or '')


def _executable(package: str, name: str) -> Path:
    from ament_index_python.packages import PackageNotFoundError, get_package_prefix

    try:
        path = Path(get_package_prefix(package)) / 'lib' / package / name
    except PackageNotFoundError:
        pytest.fail(f'{package} is not installed: run make build and the tests inside '
                    'scripts/ws-env.sh (make test does both)')
    assert path.is_file(), path
    return path


def _capture(argv: list[str], discovery: str | None) -> dict:
    env = dict(os.environ)
    env.pop(DISCOVERY_ENV, None)
    if discovery is not None:
        env[DISCOVERY_ENV] = discovery
    env['ROS_DOMAIN_ID'] = str((int(os.environ.get('ROS_DOMAIN_ID', '42')) + 57) % 102)
    out = subprocess.run(['unshare', '-n', sys.executable, str(PROBE), str(SECONDS), '--',
                          *argv], capture_output=True, text=True, env=env, timeout=90,
                         check=False)
    assert out.returncode == 0, out.stderr[-2000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


def _nodes() -> dict[str, list[str]]:
    return {
        'arm_sim': [str(_executable('arm_sim', 'arm_sim'))],
        'recorder': [str(_executable('idrrl_bags', 'recorder')), '--ros-args', '-p',
                     'bags_root:=/tmp/idrrl-netns-bags'],
        'learner': [str(_executable('idrrl_learner', 'learner')), '--ros-args', '-p',
                    'runs_root:=/tmp/idrrl-netns-runs'],
        'idrrl-replay': [str(_executable('idrrl_bags', 'idrrl-replay')), str(FIXTURE_BAGS),
                         '--disable-keyboard-controls'],
    }


# A node that leaves the range as rclpy has it (the bug the executables had): the capture
# must see it, else the test could not catch the bug coming back.
PLAIN_NODE = ('import rclpy, rclpy.node; rclpy.init(); n = rclpy.node.Node("plain"); '
              'rclpy.spin(n)')


def test_the_capture_sees_rtps_when_discovery_is_subnet() -> None:
    seen = _capture(_nodes()['arm_sim'], 'SUBNET')
    assert seen['alive_at_end'], seen['stderr_tail']
    assert seen['rtps_multicast'] > 0, seen


def test_the_capture_sees_a_plain_rclpy_node_that_sets_nothing() -> None:
    seen = _capture([sys.executable, '-c', PLAIN_NODE], None)
    assert seen['alive_at_end'], seen['stderr_tail']
    assert seen['rtps_multicast'] > 0, seen


@pytest.mark.parametrize('name', ['arm_sim', 'recorder', 'learner', 'idrrl-replay'])
def test_each_executable_sends_no_rtps_off_loopback_by_default(name: str) -> None:
    seen = _capture(_nodes()[name], None)
    # It really ran (a node that died at start would send nothing either).
    assert seen['alive_at_end'] or seen['returncode'] == 0, seen['stderr_tail']
    assert seen['rtps'] == 0, seen
