"""Run an experiment's conditions and write ``summary.json``, ``curves.csv`` and ``plot.png``."""

from __future__ import annotations

import csv
import dataclasses
import json
import os
import sys
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from idrrl_learner.agents import DRRLAgent, IDRRLAgent, QLearningAgent, ReuseAgent
from idrrl_learner.atomic import atomic_open
from idrrl_learner.config import DRRLConfig, IDRRLConfig, to_flat_dict
from idrrl_learner.config import for_reading as cfg_for_reading
from idrrl_learner.domains import DomainSpec, make_vector_env
from idrrl_learner.errors import ConfigError
from idrrl_learner.experiments import stats
from idrrl_learner.experiments.demos import (
    domain_kwargs,
    make_demonstration_sets,
)
from idrrl_learner.experiments.registry import Claim, Condition, Experiment
from idrrl_learner.experiments.report import experiment_markdown
from idrrl_learner.reducers import make_reducer
from idrrl_learner.runner import TrainingLog, greedy_lengths, train


@dataclass(frozen=True)
class RunSettings:
    runs: int
    episodes: int
    seed: int
    out: Path
    quick: bool
    jobs: int = 1
    demo_sets: int = 5          # demonstration sets (and fitted reducers) per condition
    idrrl: IDRRLConfig | None = None  # overrides of the IDRRL settings (CLI flags)
    # Ray backend (experiments/backends.py): one task per condition, on a local instance of
    # `jobs` CPUs, or on the cluster at `ray_address` ('auto', 'HOST:PORT', 'ray://HOST:PORT').
    use_ray: bool = False
    ray_address: str | None = None
    # Episodes between greedy evaluations of the arm's learners (None: the experiment's
    # eval_every; 0: none).
    eval_every: int | None = None
    # Load the conditions an earlier run with the same settings saved under out/conditions/
    # (experiments/checkpoints.py) instead of running them again.
    resume: bool = False
    # Run (and save) only these conditions, by label, and write no summary: the parts of a
    # long experiment in separate processes or machines, summarised by a later --resume.
    only: tuple[str, ...] = ()
    # Keep each running condition's whole state every so many minutes (experiments/
    # snapshots.py), for --resume to go on from part-way; 0: never.
    snapshot_minutes: float = 20.0
    # Log each condition's learning curve to TensorBoard under this directory as it grows.
    tensorboard: Path | None = None


def demo_seeds(settings: RunSettings, n_sets: int) -> list[int]:
    """Seeds of the demonstration sets; run b uses set b % n_sets."""
    return [settings.seed * 1000 + k for k in range(n_sets)]


# CAE training budget in --quick mode: a few epochs per autoencoder, enough for a first look
# and for the quick tests, not for the reported figures (which use the reducer's defaults).
QUICK_CAE = {'max_epochs': 8, 'patience': 3, 'min_epochs': 2}


def reducer_kwargs(kind: str, seed: int, spec: DomainSpec, quick: bool, *,
                   standardize: bool = True, reading: str = 'text') -> dict[str, Any]:
    """Constructor arguments of reducer ``kind`` for a demonstration set with seed ``seed``.

    Seeded kinds ('random', 'cae', 'kpca') take the demonstration set's seed; the cascade of
    autoencoders validates on a grid over the domain's state box (Sec 4.4.2), and trains on
    a small budget in quick mode (:data:`QUICK_CAE`). PCA and the random projection are
    fitted on standardised states unless ``standardize`` is False (the author's code). In
    the 'code' reading the cascade is the author's network (``architecture='code'``).
    """
    if kind == 'random':
        return {'seed': seed, 'standardize': standardize}
    if kind == 'pca':
        return {'standardize': standardize}
    if kind == 'kpca':
        return {'seed': seed}
    if kind == 'cae':
        extra = {'architecture': 'code'} if reading == 'code' else {}
        return {'seed': seed, 'low': spec.state_low, 'high': spec.state_high,
                **extra, **(QUICK_CAE if quick else {})}
    return {}


def build_agent(exp: Experiment, cond: Condition, settings: RunSettings,
                cache_dir: Path) -> tuple[ReuseAgent, Any]:
    env_kw = domain_kwargs(exp.domain, exp.env_kwargs)
    venv = make_vector_env(exp.domain, settings.runs, max_episode_steps=exp.max_episode_steps,
                           **env_kw)
    if cond.control_period != 1:
        if cond.algo != 'q':
            msg = (f'{cond.label}: control_period is implemented for Q-learning conditions only '
                   '(the demonstrations of DRRL and IDRRL are collected one step at a time)')
            raise ConfigError(msg)
        from idrrl_learner.control_period import ControlPeriodVectorEnv
        venv = ControlPeriodVectorEnv(venv, cond.control_period)
    task_spec = venv.spec   # the task's own state (the demonstrations are recorded on it)
    if cond.speed_estimates:
        if exp.domain != 'arm-code':
            msg = f'{cond.label}: speed_estimates is implemented for arm-code only'
            raise ConfigError(msg)
        venv = _with_speed_estimates(venv)
    spec = venv.spec
    seed = settings.seed
    q_cfg = dataclasses.replace(exp.q, **dict(cond.q_overrides)) if cond.q_overrides else exp.q
    if cond.algo == 'q':
        return QLearningAgent(spec, q_cfg, settings.runs, seed), venv
    # The IDRRL / DRRL settings of the experiment's reading, the CLI's flags over them, the
    # condition's own over those, and the experiment's Q-learning settings shared by all.
    if cond.algo == 'drrl':
        family: DRRLConfig | IDRRLConfig = dataclasses.replace(
            cfg_for_reading(DRRLConfig, exp.reading, d=cond.d), q=q_cfg)
    else:
        base = settings.idrrl or cfg_for_reading(IDRRLConfig, exp.reading)
        family = dataclasses.replace(base, q=q_cfg, **dict(cond.idrrl_overrides))
    n_sets = max(1, min(settings.runs, settings.demo_sets))
    seeds = demo_seeds(settings, n_sets)
    sets = make_demonstration_sets(exp.domain, cond.demos, cond.n_demo_states, seeds,
                                   q_cfg=exp.q, cache_dir=cache_dir, quick=settings.quick,
                                   env_kwargs=env_kw)
    if cond.speed_estimates:
        # Recorded on the task's state by a Q-learner without them; the estimates are what
        # this learner computes from the same episodes (speed_estimates.add_to_demonstrations).
        from idrrl_learner import speed_estimates as se
        sets = [se.add_to_demonstrations(d, task_spec) for d in sets]
    fitted = []
    for s, demos in zip(seeds, sets, strict=True):
        kw = reducer_kwargs(cond.reducer, s, spec, settings.quick,
                            standardize=family.standardize, reading=exp.reading)
        fitted.append(make_reducer(cond.reducer, **kw).fit(demos.states))
    reducers = [fitted[b % n_sets] for b in range(settings.runs)]
    if isinstance(family, DRRLConfig):
        return DRRLAgent(spec, family, reducers, settings.runs, seed), venv
    return IDRRLAgent(spec, family, reducers, settings.runs, seed), venv


def run_condition(exp: Experiment, cond: Condition, settings: RunSettings,
                  show_progress: bool = True,
                  progress: Callable[[int], Any] | None = None) -> tuple[TrainingLog, float]:
    """Train ``settings.runs`` learners of one condition in one vectorised batch.

    Finished episodes go to a progress bar of its own (``show_progress``) or to ``progress(n)``
    (a worker process reporting to its parent's bars: backends.py).

    With ``settings.snapshot_minutes`` > 0 the run's state is kept every so many minutes
    (experiments/snapshots.py); with ``settings.resume`` a kept state is gone on from.
    """
    from idrrl_learner.experiments import checkpoints, snapshots
    from idrrl_learner.experiments.collisions import CollisionProbe

    if cond.algo == 'sb3-dqn':  # a peer from outside the project (experiments/sb3_baseline.py)
        return _run_sb3(exp, cond, settings, show_progress, progress)
    cond_path = checkpoints.path_for(settings, exp.conditions.index(cond), cond)
    snap_path = snapshots.path_for(cond_path)
    fp = checkpoints.fingerprint(exp, cond, settings)
    resumed: dict[str, Any] | None = None
    if settings.resume and snap_path.exists():
        resumed = snapshots.load(snap_path, fp)
        objects = resumed['objects']
    else:
        if snap_path.exists() and settings.snapshot_minutes > 0:
            print(f'idrrl-experiment: note: {snap_path} (an earlier run part-way) will be '
                  'replaced; stop now and add --resume to go on from it instead',
                  file=sys.stderr, flush=True)
        agent, venv = build_agent(exp, cond, settings, settings.out.parent / '_demos')
        counter = None
        if exp.count_states:
            from idrrl_learner.experiments.visits import VisitCounter
            counter = VisitCounter(agent, venv.spec, exp.q.tiles, settings.episodes)
        objects = {'agent': agent, 'venv': venv, 'counter': counter,
                   'probe': CollisionProbe(agent)}
    agent, venv, counter, probe = (objects[k] for k in ('agent', 'venv', 'counter', 'probe'))
    observers = [o.observe for o in (counter, probe if probe.active else None) if o is not None]

    def observe(*args: Any) -> bool:
        return any([o(*args) for o in observers])  # a list: every observer sees every step

    snaps = None
    if settings.snapshot_minutes > 0:
        snaps = snapshots.Snapshots(snap_path, fp, settings.snapshot_minutes * 60, objects,
                                    seconds_before=0.0 if resumed is None
                                    else resumed['seconds'])
    bar = None
    if show_progress:
        from tqdm import tqdm
        done = 0 if resumed is None else done_before(resumed, settings.runs)
        bar = tqdm(total=settings.runs * settings.episodes, desc=f'{exp.name} {cond.label}',
                   unit='ep', leave=False, mininterval=1.0, initial=done)
        progress = bar.update
    elif progress is not None and resumed is not None:
        progress(done_before(resumed, settings.runs))
    t0 = time.perf_counter()
    every = exp.eval_every if settings.eval_every is None else settings.eval_every
    if every > 0 and exp.domain in ARM_DOMAINS:
        log = _train_with_evaluations(exp, cond, settings, agent, venv, every,
                                      progress, observe if observers else None, snaps,
                                      resumed)
    else:
        live = LiveCurve(cond_path.with_suffix('.live.csv'), cond.label)
        board = None if settings.tensorboard is None else TensorBoardCurve(
            settings.tensorboard / exp.name / checkpoints.slug(cond.label, lower=False))
        hooks = [h for h in (snaps, live, board) if h is not None]

        def each_step(state: Any) -> None:
            for hook in hooks:
                hook(state)

        log = train(agent, venv, settings.episodes, seed=settings.seed, progress=progress,
                    observer=observe if observers else None, snapshot=each_step,
                    resume=None if resumed is None else resumed['train'])
        cond_path.with_suffix('.live.csv').unlink(missing_ok=True)  # the condition is whole
        if board is not None:
            board.close(log)
    log.collisions = probe.metrics() if probe.active else {'collision_rate_max': 0.0}
    if bar is not None:
        bar.close()
    seconds = time.perf_counter() - t0 if snaps is None else snaps.seconds()
    if counter is not None:
        from idrrl_learner.experiments.visits import with_visits
        log = with_visits(log, counter)
    return log, seconds


def done_before(resumed: dict[str, Any], runs: int) -> int:
    """Episodes a loaded snapshot had finished (the current block's and the earlier ones)."""
    return resumed['train'].finished_episodes + sum(
        int(blk.lengths.shape[1]) * runs for blk in resumed['context'].get('blocks', []))


def _run_sb3(exp: Experiment, cond: Condition, settings: RunSettings, show_progress: bool,
             progress: Callable[[int], Any] | None) -> tuple[TrainingLog, float]:
    from idrrl_learner.experiments.sb3_baseline import run_sb3_condition

    bar = None
    if show_progress:
        from tqdm import tqdm
        bar = tqdm(total=settings.runs * settings.episodes, desc=f'{exp.name} {cond.label}',
                   unit='ep', leave=False, mininterval=1.0)
        progress = bar.update
    log, seconds = run_sb3_condition(exp.domain, settings.runs, settings.episodes,
                                     exp.max_episode_steps, settings.seed,
                                     domain_kwargs(exp.domain, exp.env_kwargs),
                                     quick=settings.quick, progress=progress)
    if bar is not None:
        bar.close()
    log.collisions = {'collision_rate_max': 0.0}
    return log, seconds


def _with_speed_estimates(env: Any) -> Any:
    from idrrl_learner import speed_estimates as se
    return se.SpeedEstimateVectorEnv(env, se.angle_indices(env.spec), se.ARM_DT_S)


def eval_env_and_starts(exp: Experiment, runs: int, control_period: int = 1,
                        speed_estimates: bool = False) -> tuple[Any, np.ndarray]:
    """A vector env of ``runs`` copies of an arm experiment and its fixed start set."""
    env = base = make_vector_env(exp.domain, runs, max_episode_steps=exp.max_episode_steps,
                                 **domain_kwargs(exp.domain, exp.env_kwargs))
    if control_period != 1:
        from idrrl_learner.control_period import ControlPeriodVectorEnv
        env = ControlPeriodVectorEnv(env, control_period)
    if speed_estimates:
        env = _with_speed_estimates(env)
    if exp.domain == 'arm-code':
        from arm_sim.task_code import eval_starts as code_starts
        return env, code_starts()
    from arm_sim.env import ArmBalanceVectorEnv, eval_starts
    # The wrappers above forward .params to the env they wrap: the base env's.
    assert isinstance(base, ArmBalanceVectorEnv)  # what domain 'arm' builds
    return env, eval_starts(base.params)


def _train_with_evaluations(exp: Experiment, cond: Condition, settings: RunSettings,
                            agent: ReuseAgent, venv: Any, every: int, progress: Any,
                            observer: Any, snaps: Any = None,
                            resumed: dict[str, Any] | None = None) -> TrainingLog:
    """Train in blocks of ``every`` episodes; after each block (and before the first), every
    learner's greedy policy runs once from each start of the fixed set (runner.greedy_lengths).

    Each block restarts the training copies (seed ``settings.seed + block``): a learner that
    has finished its block waits for the others, so the runs differ from unblocked ones.
    ``snaps`` keeps the block's loop state with the blocks and evaluations so far, and
    ``resumed`` (a loaded snapshot) goes on from them.
    """
    if resumed is None:
        eval_env, starts = eval_env_and_starts(exp, settings.runs, cond.control_period,
                                               cond.speed_estimates)
        blocks: list[TrainingLog] = []
        greedy = [greedy_lengths(agent, eval_env, starts, seed=settings.seed)]
        after = [0]
        state = None
    else:
        ctx = resumed['context']
        eval_env, starts = ctx['eval_env'], ctx['starts']
        blocks, greedy, after = ctx['blocks'], ctx['greedy'], ctx['after']
        state = resumed['train']
    done = after[-1]

    def keep(st: Any) -> None:
        snaps(st, eval_env=eval_env, starts=starts, blocks=blocks, greedy=greedy, after=after)

    while done < settings.episodes:
        n = min(every, settings.episodes - done)
        blocks.append(train(agent, venv, n, seed=settings.seed + len(blocks),
                            progress=progress, observer=observer,
                            snapshot=None if snaps is None else keep, resume=state))
        state = None
        done += n
        greedy.append(greedy_lengths(agent, eval_env, starts, seed=settings.seed + done))
        after.append(done)
    def joined(field: str) -> np.ndarray:
        """One of the blocks' _LOG_FIELDS, the blocks side by side (episodes in order)."""
        return np.concatenate([getattr(b, field) for b in blocks], axis=1)

    log = TrainingLog(returns=joined('returns'), lengths=joined('lengths'),
                      reached=joined('reached'), dims=joined('dims'),
                      unchanged=joined('unchanged'))
    log.greedy = np.stack(greedy, axis=1)
    log.greedy_after = np.asarray(after)
    return log


def run_experiment(exp: Experiment, settings: RunSettings) -> dict[str, Any] | None:
    """Run every condition (in ``settings.jobs`` processes, or as Ray tasks with
    ``settings.use_ray``) and write the three outputs.

    Each condition's result is saved under ``out/conditions/`` as it finishes; with
    ``settings.resume`` the saved ones are loaded (experiments/checkpoints.py) and only the
    others run. With ``settings.only`` just those conditions run; the others are loaded if
    saved by the end (by another process), and if some are not, nothing is summarised and
    None is returned.
    """
    from idrrl_learner.experiments import checkpoints, snapshots

    out = settings.out
    labels = [c.label for c in exp.conditions]
    unknown = [x for x in settings.only if x not in labels]
    if unknown:
        msg = f'--only {", ".join(unknown)}: {exp.name} has the conditions {", ".join(labels)}'
        raise ConfigError(msg)
    out.mkdir(parents=True, exist_ok=True)
    tasks = [(exp, c, settings) for c in exp.conditions]
    prints = [checkpoints.fingerprint(exp, c, settings) for c in exp.conditions]
    paths = [checkpoints.path_for(settings, i, c) for i, c in enumerate(exp.conditions)]
    found: dict[int, tuple[TrainingLog, float]] = {}
    if settings.resume:
        for i, path in enumerate(paths):
            if path.exists():
                found[i] = checkpoints.load(path, prints[i])
                print(f'idrrl-experiment: {exp.name}: {exp.conditions[i].label} loaded from '
                      f'{path}', file=sys.stderr, flush=True)
    todo = [i for i in range(len(tasks)) if i not in found
            and (not settings.only or labels[i] in settings.only)]

    def finished(k: int, result: tuple[TrainingLog, float]) -> None:
        i = todo[k]
        checkpoints.save(paths[i], result[0], result[1], prints[i])
        snapshots.path_for(paths[i]).unlink(missing_ok=True)  # saved: the part-way state goes
        found[i] = result
        # curves.csv as it goes: the conditions finished so far, in condition order.
        _write_curves(out / 'curves.csv', {labels[j]: found[j][0] for j in sorted(found)})

    pending = [tasks[i] for i in todo]
    if not pending:
        ran: list[tuple[TrainingLog, float]] = []
    elif settings.use_ray:
        from idrrl_learner.experiments.backends import run_on_ray
        ran = run_on_ray(pending, settings, on_result=finished)
    elif settings.jobs > 1 and len(pending) > 1:
        from idrrl_learner.experiments.backends import run_in_processes
        with ProcessPoolExecutor(max_workers=settings.jobs) as pool:
            ran = run_in_processes(pool, pending, on_result=finished)
    else:
        ran = []
        for k, t in enumerate(pending):
            ran.append(run_condition(*t))
            finished(k, ran[-1])
    found.update(zip(todo, ran, strict=True))
    if settings.only:
        # The others run elsewhere: those saved by now (by another process) complete it.
        for i, path in enumerate(paths):
            if i not in found and path.exists():
                found[i] = checkpoints.load(path, prints[i])
        if len(found) < len(tasks):
            return None
    results = [found[i] for i in range(len(tasks))]
    logs = {c.label: r[0] for c, r in zip(exp.conditions, results, strict=True)}
    seconds = {c.label: r[1] for c, r in zip(exp.conditions, results, strict=True)}
    summary = summarise(exp, settings, logs, seconds)
    _write_curves(out / 'curves.csv', logs)
    save_logs(out / 'runs.npz', logs)
    if exp.count_states:
        from idrrl_learner.experiments.visits import plot_visits, save_visits
        save_visits(out / 'visits.npz', logs)
        plot_visits(f'{exp.figure}: distinct states visited, {exp.title}', logs,
                    out / 'states.png', quick=settings.quick)
    _write_json(out / 'summary.json', summary)
    from idrrl_learner.experiments.plotting import plot_balance, plot_experiment, plot_greedy
    plot_experiment(exp, logs, out / 'plot.png', quick=settings.quick)
    text = experiment_markdown(summary)
    if exp.domain in ARM_DOMAINS:
        text += balance_markdown(summary)
        plot_balance(exp, logs, out / 'balance.png', _arm_dt(), quick=settings.quick)
        plot_greedy(exp, logs, out / 'greedy.png', _arm_dt(), quick=settings.quick)
    with atomic_open(out / 'table.md', 'wb', overwrite=True) as fh:
        fh.write(text.encode())
    return summary


def summarise(exp: Experiment, settings: RunSettings, logs: dict[str, TrainingLog],
              seconds: dict[str, float]) -> dict[str, Any]:
    from idrrl_learner.experiments.visits import visits_metrics
    metrics = {label: {**stats.per_run_metrics(log.returns), **visits_metrics(log)}
               for label, log in logs.items()}
    conds: dict[str, Any] = {}
    for label, log in logs.items():
        m = metrics[label]
        k_final = max(1, int(round(log.returns.shape[1] * 0.1)))
        cond = next(c for c in exp.conditions if c.label == label)
        conds[label] = {
            'algo': cond.algo, 'reducer': cond.reducer, 'demos': cond.demos,
            'n_demo_states': cond.n_demo_states, 'd': cond.d,
            'idrrl_overrides': dict(cond.idrrl_overrides),
            **({'q_overrides': {k: to_flat_dict(v) if dataclasses.is_dataclass(v) else v
                                for k, v in cond.q_overrides}} if cond.q_overrides else {}),
            **({'control_period': cond.control_period} if cond.control_period != 1 else {}),
            **({'speed_estimates': True} if cond.speed_estimates else {}),
            **{f'{key}_mean': float(v.mean()) for key, v in m.items()},
            **{f'{key}_sem': float(stats.mean_sem(v)[1]) for key, v in m.items()},
            'goal_rate_final': float(log.reached[:, -k_final:].mean()),
            'final_dim_mean': float(log.dims[:, -1].mean()),
            'episodes_to_full_dim_mean': _episodes_to_full(log),
            'agent_steps': log.total_steps,
            'seconds': seconds[label],
            **(log.collisions or {}),
            'steps_per_second': log.total_steps / max(seconds[label], 1e-9),
            **_length_metrics(log, k_final),
            **(_balance_metrics(log, k_final) if exp.domain in ARM_DOMAINS else {}),
            **_greedy_metrics(log),
        }
    extra: dict[str, Any] = {'thesis': dict(exp.thesis)} if exp.thesis else {}
    return {
        'experiment': exp.name, 'figure': exp.figure, 'title': exp.title,
        'domain': exp.domain, 'runs': settings.runs, 'episodes': settings.episodes,
        'seed': settings.seed, 'quick': settings.quick,
        'demo_sets': max(1, min(settings.runs, settings.demo_sets)),
        'max_episode_steps': exp.max_episode_steps,
        'env_kwargs': {k: repr(v) for k, v in exp.env_kwargs},
        'q_config': to_flat_dict(exp.q),
        # What build_agent actually ran: the experiment's Q settings inside the IDRRL config.
        'reading': exp.reading,
        'idrrl_config': to_flat_dict(dataclasses.replace(
            settings.idrrl or cfg_for_reading(IDRRLConfig, exp.reading), q=exp.q)),
        'conditions': conds,
        'claims': [{**evaluate_claim(c, metrics),
                    **({'verdict': QUICK_VERDICT} if settings.quick else {})}
                   for c in exp.claims],
        **extra,
    }


# What a claim's verdict means in a --quick run: a few runs and episodes check that the
# experiment runs, not whether the thesis's claim holds.
QUICK_VERDICT = 'quick: not a test of the claim'


def _length_metrics(log: TrainingLog, k_final: int) -> dict[str, float]:
    """Episode lengths in steps: mean over all episodes, over the last 10%, and the longest."""
    per_run_max = log.lengths.max(axis=1)
    return {
        'length_mean': float(log.lengths.mean()),
        'length_final_mean': float(log.lengths[:, -k_final:].mean()),
        'length_max': int(per_run_max.max()),
        'length_max_per_run_mean': float(per_run_max.mean()),
    }


ARM_DOMAINS = ('arm', 'arm-code')
BALANCE_TARGET_S = 60.0  # "balances the ball for the full 60 s" (Fig 4.11)


def _arm_dt() -> float:
    # Lazy: arm_sim imports idrrl_learner, never the other way round at import time.
    from arm_sim.physics import ArmParams
    return float(ArmParams().dt_s)


def _balance_metrics(log: TrainingLog, k_final: int) -> dict[str, Any]:
    """Ball balancing: how long the ball stayed on the plate, in simulated seconds.

    An episode's length is its balance time (a fall ends it, the 60 s limit truncates it);
    ``log.reached`` is True where the episode ended by termination, i.e. the ball fell.
    """
    dt = _arm_dt()
    secs = log.lengths * dt
    per_run_max = secs.max(axis=1)
    per_run_mean = secs.mean(axis=1)
    target = int(round(BALANCE_TARGET_S / dt))
    first = [int(np.flatnonzero(row >= target)[0]) + 1 if (row >= target).any() else None
             for row in log.lengths]
    return {
        'balance_s_mean': float(secs.mean()),
        'balance_s_mean_sem': float(stats.mean_sem(per_run_mean)[1]),
        'balance_s_final_mean': float(secs[:, -k_final:].mean()),
        'balance_s_max': float(per_run_max.max()),
        'balance_s_max_per_run': [float(v) for v in per_run_max],
        'fall_rate_final': float(log.reached[:, -k_final:].mean()),
        'full_time_episodes': int((~log.reached).sum()),
        'runs_reaching_full_time': int((~log.reached).any(axis=1).sum()),
        # The thesis's target, 60 s (the coded task's episodes last up to 100 s).
        'first_60s_episode_per_run': first,
        'runs_balancing_60s': sum(e is not None for e in first),
    }


def _greedy_metrics(log: TrainingLog) -> dict[str, Any]:
    """The greedy evaluations: balance time per evaluation and when each run's greedy policy
    first balances 60 s from every start of the fixed set."""
    if log.greedy is None or log.greedy_after is None:
        return {}
    dt = _arm_dt()
    secs = log.greedy * dt                       # (B, K, S)
    target = int(round(BALANCE_TARGET_S / dt))
    all_starts = np.all(log.greedy >= target, axis=2)  # (B, K)
    first = [int(log.greedy_after[np.flatnonzero(row)[0]]) if row.any() else None
             for row in all_starts]
    return {
        'greedy_after_episodes': [int(e) for e in log.greedy_after],
        'greedy_balance_s_mean': [float(v) for v in secs.mean(axis=(0, 2))],
        'greedy_balance_s_min_start_mean': [float(v) for v in secs.min(axis=2).mean(axis=0)],
        'greedy_balance_s_final_per_run': [[float(v) for v in row] for row in secs[:, -1]],
        'greedy_first_all_starts_60s_per_run': first,
        'greedy_runs_all_starts_60s_final': int(all_starts[:, -1].sum()),
        'greedy_runs_all_starts_60s_ever': sum(e is not None for e in first),
    }


def balance_markdown(summary: dict[str, Any]) -> str:
    """Ball balancing: balance times per condition, beside the thesis's numbers."""
    limit = summary['max_episode_steps'] * _arm_dt()
    lines = ['', f'Balance time (simulated seconds; an episode ends when the ball falls or at '
             f'{limit:g} s):', '',
             '| condition | mean, all episodes | mean, last 10% | longest episode | '
             'longest per run (mean) | falls, last 10% | runs with a full-length episode | '
             f'runs balancing {BALANCE_TARGET_S:g} s (first episode, mean) |',
             '|---|---|---|---|---|---|---|---|']
    for label, c in summary['conditions'].items():
        if 'balance_s_mean' not in c:
            continue
        lines.append(
            f'| {label} | {c["balance_s_mean"]:.2f} ± {c["balance_s_mean_sem"]:.2f} s | '
            f'{c["balance_s_final_mean"]:.2f} s | {c["balance_s_max"]:.2f} s | '
            f'{np.mean(c["balance_s_max_per_run"]):.2f} s | {c["fall_rate_final"]:.2f} | '
            f'{c["runs_reaching_full_time"]} of {summary["runs"]} | {_first_text(c)} |')
    greedy = {label: c for label, c in summary['conditions'].items()
              if 'greedy_after_episodes' in c}
    if greedy:
        lines += ['', 'Greedy policy (epsilon 0, learning off) from the fixed start set, mean '
                  'balance time over runs and starts after each block of episodes:', '',
                  '| condition | ' + ' | '.join(
                      f'{e}' for e in next(iter(greedy.values()))['greedy_after_episodes'])
                  + ' | runs balancing 60 s from every start (final / ever) |',
                  '|---|' + '---|' * (len(next(iter(greedy.values()))['greedy_after_episodes'])
                                      + 1)]
        for label, c in greedy.items():
            lines.append(f'| {label} | ' + ' | '.join(
                f'{v:.1f} s' for v in c['greedy_balance_s_mean'])
                + f' | {c["greedy_runs_all_starts_60s_final"]} / '
                  f'{c["greedy_runs_all_starts_60s_ever"]} of {summary["runs"]} |')
    for key, value in summary.get('thesis', {}).items():
        lines.append(f'\nThesis, {key}: {value}')
    return '\n'.join(lines) + '\n'


def _first_text(cond: dict[str, Any]) -> str:
    firsts = [e for e in cond.get('first_60s_episode_per_run', []) if e is not None]
    if not firsts:
        return '0'
    return f'{len(firsts)} (episode {np.mean(firsts):.0f})'


def _episodes_to_full(log: TrainingLog) -> float | None:
    top = log.dims.max()
    first = [int(np.flatnonzero(row == top)[0]) for row in log.dims if (row == top).any()]
    return float(np.mean(first)) if first else None


def evaluate_claim(claim: Claim, metrics: dict[str, dict[str, np.ndarray]]) -> dict[str, Any]:
    """Check one claim on per-run metrics; ``holds`` is a bool with the numbers beside it."""
    a, b = metrics[claim.a], metrics[claim.b]
    key = ('final' if claim.kind in ('same_final', 'worse_final')
           else 'states' if claim.kind == 'fewer_states' else 'auc')
    if key not in a or key not in b:
        msg = (f'claim {claim.text!r} needs the {key!r} metric of both conditions: set '
               'count_states=True on its experiment')
        raise ValueError(msg)
    t, p = stats.welch_t(a[key], b[key])
    diff = float(a[key].mean() - b[key].mean())
    if claim.kind == 'faster':
        holds = diff > 0 and p < 0.05
    elif claim.kind == 'slower':
        holds = diff < 0
    elif claim.kind == 'same_final':
        holds = p >= 0.05 or abs(diff) <= claim.tol
    elif claim.kind == 'worse_final':
        holds = diff < 0 and p < 0.05
    elif claim.kind == 'no_difference':
        holds = p >= 0.05
    elif claim.kind == 'fewer_states':
        holds = diff < 0 and p < 0.05
    else:
        msg = f'unknown claim kind {claim.kind!r}'
        raise ValueError(msg)
    return {**asdict(claim), 'metric': key, 'a_mean': float(a[key].mean()),
            'b_mean': float(b[key].mean()), 'difference': diff, 't': t, 'p': p,
            'holds': bool(holds)}


_LOG_FIELDS = ('returns', 'lengths', 'reached', 'dims', 'unchanged')
_GREEDY_FIELDS = ('greedy', 'greedy_after')


def save_logs(path: Path, logs: dict[str, TrainingLog]) -> None:
    """Every run's per-episode record, so plots and statistics can be redone without rerunning."""
    arrays: dict[str, np.ndarray] = {'labels': np.array(list(logs))}
    for i, log in enumerate(logs.values()):
        for f in _LOG_FIELDS:
            arrays[f'{i}.{f}'] = getattr(log, f)
        for f in _GREEDY_FIELDS:
            if getattr(log, f) is not None:
                arrays[f'{i}.{f}'] = getattr(log, f)
    with atomic_open(path, 'wb', overwrite=True) as fh:
        # allow_pickle spelled out (its default): no array name can then be taken for it.
        np.savez_compressed(fh, allow_pickle=True, **arrays)


def load_logs(path: Path) -> dict[str, TrainingLog]:
    with np.load(path, allow_pickle=False) as data:
        labels = [str(x) for x in data['labels']]
        logs = {label: TrainingLog(*(data[f'{i}.{f}'] for f in _LOG_FIELDS))
                for i, label in enumerate(labels)}
        for i, log in enumerate(logs.values()):
            for f in _GREEDY_FIELDS:
                if f'{i}.{f}' in data:
                    setattr(log, f, data[f'{i}.{f}'])
        return logs


def replot(out: Path, exp: Experiment) -> Path:
    """Redraw ``plot.png`` of a finished experiment from its ``runs.npz``."""
    from idrrl_learner.experiments.plotting import plot_experiment
    summary = json.loads((out / 'summary.json').read_text())
    return plot_experiment(exp, load_logs(out / 'runs.npz'), out / 'plot.png',
                           quick=bool(summary.get('quick')))


def _write_json(path: Path, data: dict[str, Any]) -> None:
    text = json.dumps(_finite_or_none(data), indent=2, allow_nan=False, default=_json_default)
    with atomic_open(path, 'wb', overwrite=True) as fh:
        fh.write(text.encode())


def _finite_or_none(o: Any) -> Any:
    """Non-finite floats become null: json never passes floats to ``default``, and Welch's t
    is +-inf when both samples are constant (e.g. --runs 1), which allow_nan=False refuses."""
    if isinstance(o, dict):
        return {k: _finite_or_none(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_finite_or_none(v) for v in o]
    if isinstance(o, (float, np.floating)) and not np.isfinite(o):
        return None
    return o


def _json_default(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    raise TypeError(f'not JSON serialisable: {type(o).__name__}')


def _write_curves(path: Path, logs: dict[str, TrainingLog],
                  done: dict[str, np.ndarray] | None = None) -> None:
    """Per condition and episode: mean and SEM of return and length, goal rate, mean dim.

    With ``done`` (label -> episodes each run has finished: a condition still running), an
    episode's row averages the runs that have finished it, and episodes none has are left out.
    """
    with atomic_open(path, 'wb', overwrite=True) as raw:
        lines: list[list[Any]] = [['condition', 'episode', 'runs', 'return_mean', 'return_sem',
                                   'length_mean', 'goal_rate', 'dim_mean']]
        for label, log in logs.items():
            finished = None if done is None or label not in done else done[label]
            for e in range(log.returns.shape[1]):
                rows = slice(None) if finished is None else np.flatnonzero(finished > e)
                r = log.returns[rows, e]
                if r.size == 0:
                    continue
                sem = r.std(ddof=1) / np.sqrt(r.size) if r.size > 1 else 0.0
                lines.append([label, e, r.size, f'{r.mean():.4f}', f'{sem:.4f}',
                              f'{log.lengths[rows, e].mean():.2f}',
                              f'{log.reached[rows, e].mean():.4f}',
                              f'{log.dims[rows, e].mean():.3f}'])
        text = _csv_text(lines)
        raw.write(text.encode())


class TensorBoardCurve:
    """``train``'s per-step hook that logs a condition's learning curve to TensorBoard as it
    grows (``idrrl-experiment --tensorboard DIR``; then ``tensorboard --logdir DIR``): for each
    episode every run has finished, the mean over runs of return, length, goal reached and
    dimension learned in, under ``DIR/<experiment>/<condition>``."""

    def __init__(self, log_dir: Path, every_s: float = 10.0) -> None:
        from torch.utils.tensorboard import SummaryWriter

        self.writer = SummaryWriter(log_dir=str(log_dir))
        self.every_s = every_s
        self.logged = 0          # episodes written so far
        self._next = time.monotonic() + every_s

    def __call__(self, state: Any) -> None:
        if time.monotonic() >= self._next:
            self.write(state.log, int(state.done_eps.min()))
            self._next = time.monotonic() + self.every_s

    def write(self, log: TrainingLog, upto: int) -> None:
        for e in range(self.logged, upto):
            self.writer.add_scalar('return/mean', float(log.returns[:, e].mean()), e)
            self.writer.add_scalar('length/mean', float(log.lengths[:, e].mean()), e)
            self.writer.add_scalar('goal_rate', float(log.reached[:, e].mean()), e)
            self.writer.add_scalar('dim/mean', float(log.dims[:, e].mean()), e)
        self.logged = max(self.logged, upto)
        self.writer.flush()

    def close(self, log: TrainingLog) -> None:
        self.write(log, log.returns.shape[1])
        self.writer.close()


class LiveCurve:
    """``train``'s per-step hook that writes a running condition's curve (curves.csv's
    columns, over the runs that have finished each episode) every ``every_s`` seconds, so a
    user can watch it grow (e.g. ``watch tail OUT/conditions/NN-label.live.csv``)."""

    def __init__(self, path: Path, label: str, every_s: float = 30.0) -> None:
        self.path, self.label, self.every_s = path, label, every_s
        self._next = time.monotonic() + every_s
        self.written = 0

    def __call__(self, state: Any) -> None:
        if time.monotonic() >= self._next:
            self.write(state)

    def write(self, state: Any) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        _write_curves(self.path, {self.label: state.log}, {self.label: state.done_eps})
        self.written += 1
        self._next = time.monotonic() + self.every_s


def _csv_text(rows: list[list[Any]]) -> str:
    import io
    buf = io.StringIO()
    csv.writer(buf, lineterminator='\n').writerows(rows)
    return buf.getvalue()


def default_jobs() -> int:
    return max(1, min(2, os.cpu_count() or 1))
