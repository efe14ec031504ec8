"""End to end, the whole loop of Sec 5.2 through the running graph: record, annotate, learn.

1. ``idrrl-bringup`` runs the graph (arm_sim, learner, recorder over DDS on loopback) for run
   ``A``: a few short episodes, recorded to ``bags/A``.
2. The reel annotator, offscreen (its :class:`~reel_annotator.main_window.MainWindow` API),
   opens ``bags/A``; a user who prefers the ball kept out of one strip of the plate
   (ball y < ``REGION_Y`` m) gives negative feedback on every stretch of the recorded episodes
   where the ball is there, and presses "Send to learner" (``send_to_learner``): the snapshot
   goes out on ``/reward_annotations`` (transient local; the window's sender stays up).
   Autosave is held back, so the learner can get the newest revision only from the topic.
3. ``idrrl-bringup`` runs run ``B`` with the same seeds, its learner taking feedback from run
   ``A`` (``feedback.runs: A``): the learner receives the snapshot, reads the annotated
   episodes' states from ``bags/A`` off its control path, builds H and learns from
   r + w H(s').

Checked: the learner's log says it applied the snapshot (annotations and samples held, nothing
rejected) and when the new H came into effect; in its ``episodes.csv`` the rows once the
feedback is held have ``feedback_samples`` equal to the samples of the annotated states,
``shaped_return`` below ``return`` where the ball went into the strip (all feedback is
negative) and equal to it in the rows before; and H, rebuilt from the same snapshot and
bags, is negative in the strip and zero away from it. Whether the region time drops is a
matter of more episodes: ``scripts/studies/arm-region-feedback.py`` (docs/reproduction.md).

Runs inside scripts/ws-env.sh after ``make build``, with its own ROS domain
(``IDRRL_FEEDBACK_E2E_DOMAIN_ID``, else the session's ROS_DOMAIN_ID).
"""

from __future__ import annotations

import os
import signal
import subprocess
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from ament_index_python.packages import PackageNotFoundError, get_package_prefix

pytest.importorskip('pytestqt')

from arm_sim.env import arm_spec
from idrrl_bags.run_index import RunIndex
from idrrl_interfaces.annotations import ANNOTATIONS_FILE, load_annotations
from idrrl_learner.episode_log import read_episodes
from idrrl_learner.feedback import FeedbackConfig, HumanFeedback
from idrrl_learner.feedback_bags import ArmDecoder, BagEpisodeSource

EPISODES = 3
MAX_EPISODE_STEPS = 300
RUN_TIMEOUT_S = 120.0
BALL_Y = 9           # state index of ball y (plate frame, m)
REGION_Y = -0.05     # the disliked strip: ball y < -0.05 m (the plate's y half-size: 0.125)
HUMAN_REWARD = -1.0
FEEDBACK = {'feedback.runs': 'A', 'feedback.variables': str(BALL_Y), 'feedback.width': 0.1,
            'feedback.shaping_weight': 2.0}


def _domain_id() -> str:
    return os.environ.get('IDRRL_FEEDBACK_E2E_DOMAIN_ID', os.environ.get('ROS_DOMAIN_ID', '73'))


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'  # mandatory here
    env['ROS_DOMAIN_ID'] = _domain_id()
    return env


def _bringup() -> Path:
    try:
        prefix = Path(get_package_prefix('idrrl_bringup'))
    except (PackageNotFoundError, ValueError, KeyError) as err:
        pytest.fail(f'idrrl_bringup is not in the ament index ({err}): make build, then run the '
                    'tests inside scripts/ws-env.sh')
    return prefix / 'lib' / 'idrrl_bringup' / 'idrrl-bringup'


def _params(tmp: Path, name: str, learner: dict[str, Any]) -> Path:
    doc = {
        'arm_sim': {'ros__parameters': {
            'mode': 'lockstep', 'ball_start': 'random', 'seed': 0,
            'max_episode_steps': MAX_EPISODE_STEPS, 'shutdown_when_done': True,
            'lockstep_republish_s': 1.0}},
        'learner': {'ros__parameters': {
            'algo': 'q', 'seed': 0, 'shutdown_when_done': True,
            'q.tiles.memory_size': 16384, **learner}},
        'recorder': {'ros__parameters': {'grace_s': 2.0}},
    }
    path = tmp / f'{name}.yaml'
    path.write_text(yaml.safe_dump(doc), encoding='utf-8')
    return path


def _run(tmp: Path, run_id: str, learner: dict[str, Any]) -> str:
    argv = [str(_bringup()), '--params', str(_params(tmp, run_id, learner)), '--run-id', run_id,
            '--runs-root', str(tmp / 'runs'), '--bags-root', str(tmp / 'bags'),
            '--episodes', str(EPISODES), '--domain-id', _domain_id()]
    proc = subprocess.Popen(argv, cwd=tmp, env=_env(), stdin=subprocess.DEVNULL,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        out, _ = proc.communicate(timeout=RUN_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        proc.send_signal(signal.SIGINT)
        try:
            out, _ = proc.communicate(timeout=60)
        except subprocess.TimeoutExpired:
            proc.kill()
            out, _ = proc.communicate()
        pytest.fail(f'idrrl-bringup {run_id} did not finish in {RUN_TIMEOUT_S:g} s\n{out}')
    assert proc.returncode == 0, f'idrrl-bringup {run_id}: exit {proc.returncode}\n{out}'
    return out


def _stretches(mask: np.ndarray) -> list[tuple[int, int]]:
    """(first, last) index of each maximal run of True."""
    out, start = [], None
    for i, inside in enumerate(mask):
        if inside and start is None:
            start = i
        elif not inside and start is not None:
            out.append((start, i - 1))
            start = None
    if start is not None:
        out.append((start, len(mask) - 1))
    return out


def test_reel_annotations_reach_the_live_learner_and_shape_its_reward(
        qtbot: Any, tmp_path: Path) -> None:
    from reel_annotator.main_window import MainWindow

    bags = tmp_path / 'bags'
    _run(tmp_path, 'A', {'feedback.enabled': False})
    source = BagEpisodeSource(bags, ArmDecoder())

    # The user, through the reel: negative feedback wherever the ball was in the strip.
    window = MainWindow(autosave_debounce_s=3600.0)
    qtbot.addWidget(window)
    with qtbot.waitSignal(window.loadFinished, timeout=30_000) as blocker:
        window.open_path(bags / 'A')
    assert blocker.args[0], blocker.args
    # Complete episodes only (a partial one after the last episode may hold late commands).
    complete = [r.number for r in RunIndex.load(bags / 'A').episodes if not r.partial]
    assert len(complete) == EPISODES
    for episode in complete:
        states = source('A', episode)
        for i0, i1 in _stretches(states.states[:, BALL_Y] < REGION_Y):
            window.store.add(episode, int(states.stamps_ns[i0]), int(states.stamps_ns[i1]),
                             HUMAN_REWARD)
    snapshot = window.store.snapshot()
    assert len(snapshot) >= 1, 'the ball never entered the strip in run A: choose another'
    assert window.send_to_learner()
    saved = bags / 'A' / ANNOTATIONS_FILE
    # "Send to learner" saves first: the file holds exactly the revision sent.
    saved_set = load_annotations(saved)
    assert saved_set.revision == snapshot.revision
    # Moved aside so that the learner cannot load it at start: what it applies below can only
    # have come over the topic.
    saved.rename(saved.with_name(saved.name + '.aside'))
    try:
        out = _run(tmp_path, 'B', {**FEEDBACK, 'feedback.bags_root': str(bags)})
    finally:
        if window.sender is not None:  # no transient-local snapshot outlives the test
            window.sender.close()
        window.close()

    # H as the learner builds it, from the same snapshot and bags.
    h = HumanFeedback(arm_spec(), FeedbackConfig(variables=str(BALL_Y), width=0.1,
                                                 shaping_weight=2.0), source)
    report = h.apply(snapshot)
    assert report.status == 'applied' and report.rejected_total == 0, report.summary()
    expected_samples = h.samples_held()
    probe = np.zeros((3, 12))
    probe[:, BALL_Y] = (-0.09, 0.0, 0.09)
    h_probe = h.value_at(0, probe)
    assert h_probe[0] < 0.0 and h_probe[2] == 0.0, h_probe

    learner_lines = [line for line in out.splitlines() if line.startswith('[learner]')]
    log = '\n'.join(learner_lines)
    assert (f"feedback (topic): feedback of run 'A' revision {snapshot.revision} for learner "
            f'0: applied; {len(snapshot)} annotations accepted, rejected: none; '
            f'{expected_samples} samples' in log), log
    assert 'in effect' in log and 'first shaped step' in log, log

    rows = read_episodes(tmp_path / 'runs' / 'B' / 'episodes.csv')
    assert len(rows) == EPISODES
    held = [r for r in rows if int(r['feedback_samples']) > 0]
    assert held, rows
    # The learner may start on the reel's older autosaved revision (loaded from
    # bags/A/annotations.json) and hold its samples until the topic's newest revision
    # arrives; from then on it holds exactly the newest revision's samples.
    allowed = {expected_samples}
    if saved_set is not None:
        h_old = HumanFeedback(arm_spec(), FeedbackConfig(variables=str(BALL_Y), width=0.1,
                                                     shaping_weight=2.0), source)
        assert h_old.apply(saved_set).status == 'applied'
        allowed.add(h_old.samples_held())
    counts = [int(r['feedback_samples']) for r in held]
    assert set(counts) <= allowed, (counts, allowed)
    assert counts[-1] == expected_samples, counts
    newest = counts.index(expected_samples)
    assert all(c == expected_samples for c in counts[newest:]), counts
    # Rows before the feedback arrived (if any) learned from the domain reward alone.
    for r in rows[:rows.index(held[0])]:
        assert float(r['shaped_return']) == float(r['return'])
    # Negative feedback only: shaping never raises the return, and lowers it where the ball
    # went into the strip.
    assert all(float(r['shaped_return']) <= float(r['return']) for r in held)
    assert any(float(r['shaped_return']) < float(r['return']) - 0.5 for r in held), rows
    # Run A (feedback off) wrote the same columns with shaped == unshaped.
    rows_a = read_episodes(tmp_path / 'runs' / 'A' / 'episodes.csv')
    assert all(r['shaped_return'] == r['return'] and r['feedback_samples'] == '0'
               for r in rows_a)
