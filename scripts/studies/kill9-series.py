#!/usr/bin/env python3
r"""kill -9 series: what a crash of the recorder, the learner or the reel (while it autosaves)
leaves on disk, over many seeded trials (docs/reliability.md).

Per trial, at a time drawn from the trial's seed:

- ``recorder``: ``idrrl-bringup`` runs a short lockstep run (the default config, 6 episodes)
  and the recorder process gets SIGKILL, 0-4 s after the run's first episode closed.
  Afterwards every episode bag is opened with rosbags
  (AnyReader) and mcap (seeking reader); those that do not open are given to
  ``idrrl-bag recover`` and opened again. Counted: episodes readable at once, episodes
  truncated, recovered and readable after, messages recovered.
- ``learner``: the same run, the learner process gets SIGKILL (0-4 s after the first
  episode closed). Then its checkpoint is loaded
  (idrrl_learner.checkpoint.load_agent), learner.json and episodes.csv are compared, and the
  run is resumed (``learner.resume: true``) to its 6 episodes. Counted: checkpoint loads,
  resumed run completes, episodes logged twice or missing, episodes re-run (lost work).
- ``reel``: a reel window (offscreen, in a child process) on a recorded run adds an
  annotation every few milliseconds with autosave on every change and reports each save it
  completed; it gets SIGKILL. Then the annotation file is loaded and the lock taken. Counted:
  file loads, annotations on disk vs the last save the child reported, lock free, temporary
  files left.

Run inside the workspace environment (it starts the installed executables):

    QT_QPA_PLATFORM=offscreen ROS_DOMAIN_ID=70 scripts/ws-env.sh \\
        python scripts/studies/kill9-series.py recorder --trials 20 --out /tmp/k9 --json rec.json

Prints one line per trial and a summary; --json keeps the per-trial records.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

EPISODES = 6
BRINGUP_TIMEOUT_S = 240.0


def _exe(package: str, name: str) -> str:
    from ament_index_python.packages import get_package_prefix

    return str(Path(get_package_prefix(package)) / 'lib' / package / name)


def _pids(pattern: str) -> list[int]:
    out = subprocess.run(['pgrep', '-f', pattern], capture_output=True, text=True, check=False)
    return [int(p) for p in out.stdout.split()]


def _bringup(out: Path, run_id: str, extra_params: Path | None, bags: Path) -> subprocess.Popen:
    cmd = [_exe('idrrl_bringup', 'idrrl-bringup'), '--run-id', run_id,
           '--runs-root', str(out / 'runs'), '--bags-root', str(bags),
           '--episodes', str(EPISODES)]
    if extra_params is not None:
        cmd += ['--params', str(extra_params)]
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True)


def _kill_when(target_pattern: str, delay_s: float, proc: subprocess.Popen,
               run_bags: Path) -> dict[str, Any]:
    """SIGKILL the process matching ``target_pattern`` ``delay_s`` after the run's first
    episode was closed (its index lists it: the graph is up and stepping, which a kill while
    the simulator still waits for the learner would not show)."""
    t0 = time.monotonic()
    pid = None
    while time.monotonic() - t0 < 120.0 and proc.poll() is None:
        found = _pids(target_pattern)
        if found and _indexed(run_bags) >= 1:
            pid = found[0]
            break
        time.sleep(0.05)
    if pid is None:
        return {'killed': False, 'why': 'target never started'}
    time.sleep(delay_s)
    if proc.poll() is not None:
        return {'killed': False, 'why': f'run ended before the kill ({delay_s:.2f} s)'}
    try:
        os.kill(pid, signal.SIGKILL)
    except ProcessLookupError:
        return {'killed': False, 'why': 'target gone before the kill'}
    return {'killed': True, 'after_s': round(delay_s, 3)}


def _indexed(run_bags: Path) -> int:
    try:
        return len(json.loads((run_bags / 'index.json').read_text()).get('episodes', []))
    except (OSError, ValueError, AttributeError):
        return 0


def _finish(proc: subprocess.Popen) -> tuple[int, str]:
    try:
        text, _ = proc.communicate(timeout=BRINGUP_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        text, _ = proc.communicate()
        return -9, text
    return proc.returncode, text


def _readable(bag: Path) -> tuple[bool, int, str]:
    """Whether rosbags AND mcap read the bag fully; its message count; why not."""
    from mcap.reader import make_reader
    from rosbags.highlevel import AnyReader

    try:
        with AnyReader([bag]) as reader:
            n = sum(1 for _ in reader.messages())
        files = sorted(bag.glob('*.mcap'))
        with files[0].open('rb') as fh:
            m = sum(1 for _ in make_reader(fh).iter_messages())
    except Exception as err:
        return False, 0, f'{type(err).__name__}: {err}'[:200]
    if m != n:
        return False, n, f'rosbags read {n} messages, mcap {m}'
    return True, n, ''


def trial_recorder(out: Path, k: int, rng: random.Random) -> dict[str, Any]:
    run_id = f'k9rec-{k}'
    bags = out / 'bags'
    proc = _bringup(out, run_id, None, bags)
    kill = _kill_when(f"lib/idrrl_bags/recorder .*run_id:='{run_id}'", rng.uniform(0.0, 4.0),
                      proc, bags / run_id)
    code, text = _finish(proc)
    rec: dict[str, Any] = {'trial': k, **kill, 'bringup_exit': code}
    run_dir = bags / run_id
    episodes = sorted(p for p in run_dir.iterdir() if p.is_dir()) if run_dir.is_dir() else []
    rec.update(episodes=len(episodes), readable=0, truncated=0, recovered=0,
               recovered_messages=0, unrecoverable=[])
    for ep in episodes:
        ok, _, _ = _readable(ep)
        if ok:
            rec['readable'] += 1
            continue
        rec['truncated'] += 1
        res = subprocess.run([_exe('idrrl_bags', 'idrrl-bag'), 'recover', str(ep), '--min-age',
                              '0'], capture_output=True, text=True, check=False)
        ok, n, why = _readable(ep)
        if ok:
            rec['recovered'] += 1
            rec['recovered_messages'] += n
        else:
            rec['unrecoverable'].append(f'{ep.name}: exit {res.returncode} '
                                        f'{res.stderr.strip()[:120]} / {why}')
    return rec


def _learner_resume_params(out: Path, run_id: str) -> Path:
    import yaml
    from ament_index_python.packages import get_package_share_directory

    base = Path(get_package_share_directory('idrrl_bringup')) / 'config' / 'bringup.yaml'

    doc = yaml.safe_load(base.read_text())
    doc['learner']['ros__parameters']['resume'] = True
    path = out / f'{run_id}-resume.yaml'
    path.write_text(yaml.safe_dump(doc))
    return path


def trial_learner(out: Path, k: int, rng: random.Random) -> dict[str, Any]:
    from idrrl_learner.checkpoint import load_agent

    run_id = f'k9lrn-{k}'
    proc = _bringup(out, run_id, None, out / 'bags')
    kill = _kill_when(f"lib/idrrl_learner/learner .*run_id:='{run_id}'",
                      rng.uniform(0.0, 4.0), proc, out / 'bags' / run_id)
    code, _ = _finish(proc)
    rec: dict[str, Any] = {'trial': k, **kill, 'bringup_exit': code}
    run = out / 'runs' / run_id
    ckpt = run / 'checkpoint.npz'
    try:
        load_agent(ckpt)
        rec['checkpoint_loads'] = True
    except Exception as err:
        rec['checkpoint_loads'] = ckpt.exists() is False and 'no checkpoint yet'
        rec['checkpoint_error'] = f'{type(err).__name__}: {err}'[:200]
    info = json.loads((run / 'learner.json').read_text()) if (run / 'learner.json').exists() \
        else {}
    rows_before = _episode_rows(run)
    rec['episodes_done_before'] = info.get('episodes_done')
    rec['csv_rows_before'] = len(rows_before)
    rec['temps_left'] = sorted(p.name for p in run.rglob('*.tmp'))
    if not ckpt.exists():
        rec['resumed'] = 'nothing to resume (killed before the first checkpoint)'
        return rec
    params = _learner_resume_params(out, run_id)
    proc = _bringup(out, run_id, params, out / 'bags-resume')
    code2, text2 = _finish(proc)
    rows = _episode_rows(run)
    numbers = [int(r['episode']) for r in rows]
    rec.update(resume_exit=code2, csv_rows_after=len(rows),
               duplicated=len(numbers) - len(set(numbers)),
               missing=sorted(set(range(min(numbers, default=0), EPISODES)) - set(numbers)),
               resumed=code2 == 0 and len(set(numbers)) >= EPISODES,
               temps_after_resume=sorted(p.name for p in run.rglob('*.tmp')))
    if code2 != 0:
        rec['resume_tail'] = text2[-400:]
    return rec


def _episode_rows(run: Path) -> list[dict[str, str]]:
    path = run / 'episodes.csv'
    if not path.exists():
        return []
    with path.open(newline='') as fh:
        return list(csv.DictReader(fh))


_REEL_CHILD = r"""
import sys, time
from pathlib import Path
from PySide6.QtWidgets import QApplication
from reel_annotator.main_window import MainWindow

run_dir = Path(sys.argv[1])
app = QApplication([])
window = MainWindow(autosave_debounce_s=0.0)
done = []
window.loadFinished.connect(lambda ok, msg: done.append((ok, msg)))
window.open_path(run_dir)
while not done:
    app.processEvents()
assert done[0][0], done[0][1]
s = window.bag.start_ns
print('ready', flush=True)
k = 0
while True:
    window.store.add(0, s + k * 10**6, s + k * 10**6 + 500_000, -1.0)
    k += 1
    t0 = time.monotonic()
    while window.store.dirty and time.monotonic() - t0 < 5.0:
        app.processEvents()
    if not window.store.dirty:
        print('saved', window.store.revision, len(window.store.snapshot()), flush=True)
"""


def trial_reel(out: Path, k: int, rng: random.Random, template: Path) -> dict[str, Any]:
    from filelock import FileLock, Timeout

    from idrrl_interfaces.annotations import ANNOTATIONS_FILE, load_annotations, lock_path

    run_dir = Path(shutil.copytree(template, out / f'reel-{k}'))
    env = dict(os.environ, QT_QPA_PLATFORM='offscreen')
    child = subprocess.Popen([sys.executable, '-c', _REEL_CHILD, str(run_dir)],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                             env=env)
    assert child.stdout is not None
    first = child.stdout.readline().strip()
    rec: dict[str, Any] = {'trial': k}
    if first != 'ready':
        child.kill()
        rec['error'] = f'child did not open the run: {first!r} {child.stderr.read()[-300:]}'
        return rec
    delay = rng.uniform(0.2, 3.0)
    time.sleep(delay)
    child.send_signal(signal.SIGKILL)
    lines, _ = child.communicate(timeout=30)
    saved = [line.split() for line in lines.splitlines() if line.startswith('saved')]
    last = (int(saved[-1][1]), int(saved[-1][2])) if saved else (0, 0)
    path = run_dir / ANNOTATIONS_FILE
    rec.update(after_s=round(delay, 3), saves_reported=len(saved),
               last_saved_revision=last[0], last_saved_count=last[1])
    try:
        aset = load_annotations(path)
        rec.update(file_loads=True, on_disk_revision=aset.revision, on_disk_count=len(aset))
        rec['lost_saved'] = max(0, last[1] - len(aset))
    except Exception as err:
        rec.update(file_loads=False, error=f'{type(err).__name__}: {err}'[:200])
    try:
        with FileLock(lock_path(path), thread_local=False).acquire(timeout=2.0):
            rec['lock_free'] = True
    except Timeout:
        rec['lock_free'] = False
    rec['temps_left'] = sorted(p.name for p in run_dir.glob('.*.tmp'))
    return rec


def summarise(target: str, records: list[dict[str, Any]]) -> dict[str, Any]:
    n = len(records)
    if target == 'recorder':
        return {'trials': n, 'killed': sum(r.get('killed', False) for r in records),
                'episodes': sum(r['episodes'] for r in records),
                'readable_at_once': sum(r['readable'] for r in records),
                'truncated': sum(r['truncated'] for r in records),
                'recovered': sum(r['recovered'] for r in records),
                'unrecoverable': sum(len(r['unrecoverable']) for r in records),
                'recovered_messages': sum(r['recovered_messages'] for r in records)}
    if target == 'learner':
        resumable = [r for r in records if 'resume_exit' in r]
        return {'trials': n, 'killed': sum(r.get('killed', False) for r in records),
                'checkpoint_loads': sum(r.get('checkpoint_loads') is True for r in records),
                'no_checkpoint_yet': n - len(resumable),
                'resumed_to_the_end': sum(r.get('resumed') is True for r in resumable),
                'episodes_logged_twice': sum(r.get('duplicated', 0) for r in resumable),
                'episodes_missing': sum(len(r.get('missing', [])) for r in resumable),
                'temps_left_after_kill': sum(len(r['temps_left']) for r in records)}
    return {'trials': n, 'file_loads': sum(r.get('file_loads') is True for r in records),
            'saved_annotations_lost': sum(r.get('lost_saved', 0) for r in records),
            'lock_free_after_kill': sum(r.get('lock_free') is True for r in records),
            'temps_left': sum(len(r.get('temps_left', [])) for r in records),
            'saves_reported': sum(r.get('saves_reported', 0) for r in records)}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    p.add_argument('target', choices=('recorder', 'learner', 'reel'))
    p.add_argument('--trials', type=int, default=20)
    p.add_argument('--seed', type=int, default=0)
    p.add_argument('--out', type=Path, required=True, help='new working directory')
    p.add_argument('--json', type=Path, default=None)
    args = p.parse_args(argv)
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    out = args.out.resolve()
    out.mkdir(parents=True, exist_ok=False)
    template = None
    if args.target == 'reel':
        from arm_sim.sample_run import record_arm_run
        template = record_arm_run(out / 'template', 'run', episodes=2, max_episode_steps=250,
                                  seed=3)
    records = []
    t0 = time.monotonic()
    for k in range(args.trials):
        rng = random.Random(args.seed * 1000 + k)
        if args.target == 'recorder':
            rec = trial_recorder(out, k, rng)
        elif args.target == 'learner':
            rec = trial_learner(out, k, rng)
        else:
            rec = trial_reel(out, k, rng, template)
        records.append(rec)
        print(json.dumps(rec), flush=True)
    summary = {'target': args.target, 'seed': args.seed,
               'seconds': round(time.monotonic() - t0, 1), **summarise(args.target, records)}
    print(json.dumps(summary), flush=True)
    if args.json is not None:
        args.json.write_text(json.dumps({'summary': summary, 'trials': records}, indent=1))
    return 0


if __name__ == '__main__':
    sys.exit(main())
