"""The Ray backend of idrrl-experiment: same results as local processes, clean errors."""

from __future__ import annotations

import dataclasses
import re
import subprocess
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from idrrl_learner.errors import DemonstrationError
from idrrl_learner.experiments import backends
from idrrl_learner.experiments.cli import main
from idrrl_learner.experiments.execute import RunSettings, load_logs, run_experiment
from idrrl_learner.experiments.registry import EXPERIMENTS, Condition

ARRAYS = ('returns', 'lengths', 'reached', 'dims', 'unchanged')


@pytest.fixture(scope='module')
def ray_local() -> Iterator[Any]:
    """A local, loopback-only instance of 2 CPUs (ray.init(num_cpus=2,
    include_dashboard=False) with the backend's settings), shut down after the module."""
    ray = backends.start_local(num_cpus=2)
    try:
        yield ray
    finally:
        ray.shutdown()


def test_ray_gives_the_local_backends_per_episode_arrays(
        ray_local: Any, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # Separate parents: each backend collects its own demonstrations (no shared cache).
    ray_out, local_out = tmp_path / 'ray' / 'out', tmp_path / 'local' / 'out'
    argv = ['main', '--quick', '--runs', '2', '--episodes', '6', '--seed', '3']
    assert main([*argv, '--ray', '--out', str(ray_out)]) == 0
    err = capsys.readouterr().err
    for label in ('Q-learning', 'IDRRL'):
        assert re.search(rf'main: {label} finished in \d+\.\d s \(\d/2, Ray\)', err), err
    exp = EXPERIMENTS['main']
    local = run_experiment(exp, RunSettings(runs=2, episodes=6, seed=3, out=local_out,
                                            quick=True, jobs=2))
    assert 'finished in' in capsys.readouterr().err   # the process pool reports too
    ray_logs, local_logs = load_logs(ray_out / 'runs.npz'), load_logs(local_out / 'runs.npz')
    assert list(ray_logs) == list(local_logs) == [c.label for c in exp.conditions]
    for label, log in ray_logs.items():
        for name in ARRAYS:
            a, b = getattr(log, name), getattr(local_logs[label], name)
            assert a.dtype == b.dtype and a.shape == b.shape == (2, 6), (label, name)
            np.testing.assert_array_equal(a, b, err_msg=f'{label} {name}')
    assert list(local['conditions']) == list(ray_logs)
    # Both runs wrote the demonstration cache beside their --out (atomically).
    assert list((tmp_path / 'ray' / '_demos').glob('*.npz'))
    assert not list((tmp_path / 'ray' / '_demos').glob('*.tmp'))


def test_a_figure_in_the_code_reading_gives_the_same_arrays_on_ray(
        ray_local: Any, tmp_path: Path) -> None:
    """``idrrl-experiment NAME --reading code --ray`` equals the local run, episode by episode."""
    argv = ['main', '--reading', 'code', '--runs', '2', '--episodes', '1', '--seed', '1',
            '--demo-sets', '1']
    ray_out, local_out = tmp_path / 'ray' / 'out', tmp_path / 'local' / 'out'
    assert main([*argv, '--ray', '--out', str(ray_out)]) == 0
    assert main([*argv, '--jobs', '1', '--out', str(local_out)]) == 0
    ray_logs, local_logs = load_logs(ray_out / 'runs.npz'), load_logs(local_out / 'runs.npz')
    assert list(ray_logs) == list(local_logs) == ['Q-learning', 'IDRRL']
    for label, log in ray_logs.items():
        for name in ARRAYS:
            np.testing.assert_array_equal(getattr(log, name), getattr(local_logs[label], name),
                                          err_msg=f'{label} {name}')
    assert ray_logs['Q-learning'].lengths.max() > 1000   # the code's 2,000-step episodes


def test_an_idrrl_error_in_a_task_is_raised_as_itself(ray_local: Any, tmp_path: Path) -> None:
    exp = dataclasses.replace(EXPERIMENTS['main'], name='bad-demos', claims=(),
                              conditions=(Condition('bad', 'idrrl', demos='nonsense'),))
    settings = RunSettings(runs=1, episodes=1, seed=0, out=tmp_path / 'out', quick=True,
                           use_ray=True)
    with pytest.raises(DemonstrationError, match='unknown demonstration quality') as info:
        run_experiment(exp, settings)
    assert type(info.value) is DemonstrationError   # not Ray's wrapper, no remote traceback
    assert 'Traceback' not in str(info.value)


@pytest.mark.parametrize('address', ['127.0.0.1:1', 'ray://127.0.0.1:1'])
def test_an_unreachable_address_is_a_clean_error(
        address: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code = main(['main', '--quick', '--runs', '1', '--episodes', '1', '--ray', address,
                 '--out', str(tmp_path / 'out')])
    assert code == 1
    err = capsys.readouterr().err
    assert f"idrrl-experiment: error: cannot reach the Ray cluster at '{address}'" in err
    assert 'Traceback' not in err


def test_the_local_instance_listens_on_loopback_only(ray_local: Any) -> None:
    try:
        out = subprocess.run(['ss', '-ltnuHp'], capture_output=True, text=True, timeout=10,
                             check=True).stdout
    except (OSError, subprocess.SubprocessError):
        pytest.skip('ss (iproute2) is not available')
    ray_lines = [line for line in out.splitlines()
                 if re.search(r'"(raylet|gcs_server|ray::[^"]*)"', line)]
    assert ray_lines, out
    for line in ray_lines:
        local = line.split()[4]          # Netid State Recv-Q Send-Q Local-Address:Port ...
        assert re.match(r'(127\.0\.0\.1|\[::ffff:127\.0\.0\.1\]|\[::1\]):\d+$', local), line
