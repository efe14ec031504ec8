"""Fig 5.4: the deceptive maze with and without human feedback at episodes 10, 50 and 100.

``idrrl-experiment fig5.4`` runs ``runs`` seeded Q-learners per condition (one vectorised
batch each) for ``episodes`` episodes of at most 1,000 steps:

* ``no feedback``: Q-learning on the domain reward alone;
* ``feedback (shaping)``: the same learners (same seeds, so identical until the first session),
  each with its own virtual user: the episodes a session will review are recorded as bags
  (``bags/<run_id>/``, one bag per episode, :func:`~idrrl_learner.feedback_bags.
  write_maze_episode`); after episodes 10, 50 and 100 the user
  (:mod:`~idrrl_learner.experiments.virtual_user`) reads those bags and writes the run's
  ``annotations.json``; the learner loads the file, resolves each annotation to the states in
  its span by reading the bags (:class:`~idrrl_learner.feedback_bags.BagEpisodeSource`),
  rebuilds its H (:class:`~idrrl_learner.feedback.HumanFeedback`) and from the next step on
  learns from ``r + w * H(s')``;
* optionally (``--with-direct-q``) ``feedback (direct Q)``: the same annotations applied as direct
  Q updates (:func:`~idrrl_learner.feedback.apply_direct_updates`) instead of shaping.

The code reading (``--reading code``, :func:`code_settings`; default ``--out``
``results/fig5.4-code``) runs the maze as the thesis author's code poses it ('maze-code',
:mod:`~idrrl_learner.domains.maze_code`: 3 forward actions at 0.5 m/s, 0.1 s steps, the
laser's -10, 10 x the decrease of the straight-line distance to the target, +1000 in the goal
box) with the code's learner (Q(lambda) with accumulating traces, lambda 0.5, gamma 0.99,
alpha 0.1, epsilon 0.1; 32 tilings of 0.05 m x 0.05 m x 0.1 rad, hashed into 2^22 float32
rows; tiles first seen U[0, 1/32]; the TD target bootstraps after the goal too), 20 runs x 200
episodes of at most 1,000 steps (the code's HRI2016), feedback after episodes 10, 50, 100.
Its conditions: ``no feedback``, one per feedback integration (``integrations``: by default
``shaping``, ``direct_q_code`` -- the code's own --, ``near_state`` and ``potential``; see
:mod:`idrrl_learner.feedback`), each learner with its own virtual user (judging through
:class:`~idrrl_learner.experiments.virtual_user.CodeMazeJudgeLayout` with the user's time
settings scaled to the 0.1 s step, :data:`~idrrl_learner.experiments.virtual_user.CODE_USER`),
and an upper bound, ``oracle (...)`` (``oracle``; default with shaping): from the first
session on, every learner has the annotations of ``oracle_episodes`` recorded traversals of
the true path by a scripted pure-pursuit driver, +1 on all of each (:func:`record_code_oracle`;
applied once, not re-given at later sessions). All conditions share the seeds, so they are
identical until the first session (``--fig54-integrations`` and ``--fig54-oracle`` choose the
conditions). The summary adds per condition the goal-reach rate, return, time in the trap (the
inside of the inner U) and best progress along the true path per block of episodes, the
direct updates per session, and Welch tests of each feedback condition against ``no
feedback`` on the final return and the final time in the trap (``comparisons``); curves.csv
gains a ``progress_m`` column and plot.png a progress panel.

Outputs in ``--out`` (default ``results/fig5.4``): ``summary.json`` (settings, per-condition
metrics, per-session annotation counts and modelled times, rejections, claims),
``curves.csv`` (per condition and episode: mean and SEM of the return, goal-reach rate),
``runs.npz``, ``table.md``, ``plot.png`` (return and goal-reach rate per episode) and
``paths.png`` (the maze with the last episode of the first runs of each condition and run 0's
H). ``idrrl-experiment maze-layout`` draws ``maze-layout.png`` (the layout alone).
"""

from __future__ import annotations

import dataclasses
import math
import shutil
from pathlib import Path
from typing import Any

from idrrl_learner.atomic import atomic_open
from idrrl_learner.config import (
    to_flat_dict,
)
from idrrl_learner.domains.maze import (
    DEFAULT_LAYOUT,
    MazeLayout,
)
from idrrl_learner.domains.maze_code import (
    CODE_LAYOUT,
    CodeMazeLayout,
)
from idrrl_learner.domains.maze_code import DOMAIN_NAME as CODE_DOMAIN
from idrrl_learner.errors import ConfigError
from idrrl_learner.experiments import stats
from idrrl_learner.experiments.maze_conditions import (
    _KEYS,
    NO_FEEDBACK,
    QUICK,
    QUICK_CODE,
    SHAPING,
    THESIS,
    THESIS_CODE,
    ConditionResult,
    Fig54Settings,
    _apply_summary,
    _code_metrics,
    _metrics,
    _trap,
    code_settings,
    run_condition,
)
from idrrl_learner.experiments.maze_oracles import VARIANTS, record_code_oracle, record_oracle
from idrrl_learner.experiments.maze_report import (
    _save_runs,
    _write_curves,
    _write_json,
    fig54_markdown,
    plot_fig54,
    plot_layout,
    plot_paths,
)
from idrrl_learner.experiments.virtual_user import (
    summarize_sessions,
)
from idrrl_learner.feedback import (
    INTEGRATIONS,
)


def _claims(results: dict[str, ConditionResult]) -> list[dict[str, Any]]:
    out = []
    # The text's claims are about its shaping condition (or the first feedback condition).
    fed = SHAPING if SHAPING in results else next(k for k in results if k != NO_FEEDBACK)
    none = results[NO_FEEDBACK].log
    shaped = results[fed].log
    m_none = _metrics(none, results[NO_FEEDBACK].trap)
    m_shaped = _metrics(shaped, results[fed].trap)
    out.append({'text': 'without feedback the return converges near 0 (|mean return, last '
                        '10% of episodes| <= 10, i.e. 1% of the goal reward)',
                'measured': m_none['final_return_mean'],
                'holds': abs(m_none['final_return_mean']) <= 10.0})
    out.append({'text': 'without feedback the goal is never reached',
                'measured': m_none['goal_episodes'], 'holds': m_none['goal_episodes'] == 0})
    out.append({'text': 'with feedback the goal is reached in nearly every episode by the end '
                        '(goal-reach rate, last 10% of episodes, >= 0.9)',
                'measured': m_shaped['goal_rate_final'],
                'holds': m_shaped['goal_rate_final'] >= 0.9})
    k = m_shaped['final_episodes']
    t, p = stats.welch_t(shaped.returns[:, -k:].mean(axis=1), none.returns[:, -k:].mean(axis=1))
    out.append({'text': 'with feedback the final return is higher than without (Welch p < 0.05)',
                'measured': m_shaped['final_return_mean'] - m_none['final_return_mean'],
                'p': p, 'holds': bool(m_shaped['final_return_mean'] > m_none['final_return_mean']
                                      and p < 0.05)})
    trap_none = _trap(results[NO_FEEDBACK])[:, -k:].mean(axis=1)
    trap_shaped = _trap(results[fed])[:, -k:].mean(axis=1)
    t, p = stats.welch_t(trap_shaped, trap_none)
    out.append({'text': '(ours) feedback takes the agent out of the trap: less time on the '
                        'wrong side near the wall, last 10% of episodes (Welch p < 0.05)',
                'measured': float(trap_shaped.mean() - trap_none.mean()), 'p': p,
                'holds': bool(trap_shaped.mean() < trap_none.mean() and p < 0.05)})
    return out


def _code_claims(results: dict[str, ConditionResult],
                 comparisons: dict[str, dict[str, Any]]) -> list[dict[str, Any]]:
    """The thesis's claims that carry over to the code's maze, per virtual-user condition.

    (The text's "return near 0 without feedback" does not: the code's reward charges -10 for
    every step at a wall, so a trapped robot's return is far below 0.)
    """
    none = _metrics(results[NO_FEEDBACK].log)
    out = [{'text': 'without feedback the goal is never reached',
            'measured': none['goal_episodes'], 'holds': none['goal_episodes'] == 0}]
    for lab, res in results.items():
        if lab == NO_FEEDBACK or lab.startswith('oracle'):
            continue
        m = _metrics(res.log)
        c = comparisons[lab]
        out.append({'text': f'{lab}: the goal is reached in nearly every episode by the end '
                            '(goal-reach rate, last 10% of episodes, >= 0.9)',
                    'measured': m['goal_rate_final'], 'holds': m['goal_rate_final'] >= 0.9})
        out.append({'text': f'{lab}: the final return is higher than without feedback '
                            '(Welch p < 0.05)',
                    'measured': c['final_return_diff'], 'p': c['final_return_p'],
                    'holds': bool(c['final_return_diff'] > 0 and c['final_return_p'] < 0.05)})
        out.append({'text': f'(ours) {lab}: less time in the trap (inside the inner U) than '
                            'without feedback, last 10% of episodes (Welch p < 0.05)',
                    'measured': c['trap_final_diff'], 'p': c['trap_final_p'],
                    'holds': bool(c['trap_final_diff'] < 0 and c['trap_final_p'] < 0.05)})
    return out


def _comparisons(results: dict[str, ConditionResult]) -> dict[str, dict[str, Any]]:
    """Welch tests of each feedback condition against no feedback: final return and trap time
    (per-run means over the last 10% of episodes)."""
    none = results[NO_FEEDBACK]
    k = _metrics(none.log)['final_episodes']
    r0 = none.log.returns[:, -k:].mean(axis=1)
    t0 = _trap(none)[:, -k:].mean(axis=1)
    out = {}
    for lab, res in results.items():
        if lab == NO_FEEDBACK:
            continue
        r1 = res.log.returns[:, -k:].mean(axis=1)
        t1 = _trap(res)[:, -k:].mean(axis=1)
        tr, pr = stats.welch_t(r1, r0)
        tt, pt = stats.welch_t(t1, t0)
        out[lab] = {'final_return_diff': float(r1.mean() - r0.mean()), 'final_return_t': tr,
                    'final_return_p': pr, 'trap_final_diff': float(t1.mean() - t0.mean()),
                    'trap_final_t': tt, 'trap_final_p': pt}
    return out


def _layout_summary(layout: MazeLayout | CodeMazeLayout) -> dict[str, Any]:
    if isinstance(layout, CodeMazeLayout):
        return {'domain': CODE_DOMAIN, 'start': list(layout.start),
                'target': list(layout.target), 'goal_box': list(layout.goal_box),
                'trap': list(layout.trap), 'true_path': [list(p) for p in layout.true_path],
                'true_path_length_m': layout.true_path_length_m}
    return {'walls': [list(map(list, w)) for w in layout.walls],
            'start': list(layout.start), 'goal': list(layout.goal),
            'goal_radius_m': layout.goal_radius_m}


def run_fig54(settings: Fig54Settings, out: Path, *, show_progress: bool = True
              ) -> dict[str, Any]:
    """Run the conditions, write the outputs (see the module docstring), return the summary."""
    out.mkdir(parents=True, exist_ok=True)
    code = settings.reading == 'code'
    results: dict[str, ConditionResult] = {}
    oracles: dict[str, Any] = {}
    for cond in settings.conditions():
        aset, tag = None, None
        if cond.oracle:
            assert cond.integration is not None  # an oracle condition names its integration
            tag = f'oracle_{_KEYS[cond.integration]}'
            shutil.rmtree(out / 'bags' / tag, ignore_errors=True)
            layout = settings.layout  # a CodeMazeLayout exactly when code (__post_init__)
            aset = (record_code_oracle(out / 'bags' / tag, layout, n=settings.oracle_episodes)
                    if isinstance(layout, CodeMazeLayout)
                    else record_oracle(out / 'bags' / tag, layout, n=settings.oracle_episodes))
            oracles[cond.label] = {'integration': cond.integration,
                                   'annotations': len(aset.annotations),
                                   'positive': sum(a.reward > 0 for a in aset.annotations),
                                   'negative': sum(a.reward < 0 for a in aset.annotations),
                                   'after_episode': settings.user.sessions[0]}
        results[cond.label] = run_condition(cond.label, settings, out, show_progress,
                                            oracle=aset, tag=tag,
                                            integration=cond.integration)
    conditions = {}
    for lab, res in results.items():
        conditions[lab] = {
            **_metrics(res.log, res.trap, res.progress), 'seconds': res.seconds,
            'agent_steps': res.log.total_steps,
            'bag_write_seconds': res.bag_seconds, 'virtual_user_seconds': res.user_seconds,
            'sessions': summarize_sessions(res.sessions) if res.sessions else {},
            'applies': _apply_summary(res.applies),
        }
        if code:
            conditions[lab].update(_code_metrics(res))
    summary: dict[str, Any] = {
        'experiment': 'fig5.4', 'figure': 'Fig 5.4', 'reading': settings.reading,
        'title': 'Deceptive maze: Q-learning with and without human feedback (virtual user)',
        'runs': settings.runs, 'episodes': settings.episodes,
        'max_episode_steps': settings.max_episode_steps, 'seed': settings.seed,
        'quick': settings.quick, 'q_config': to_flat_dict(settings.q),
        'feedback_config': to_flat_dict(settings.feedback),
        'virtual_user': {k: (list(v) if isinstance(v, tuple) else v)
                         for k, v in dataclasses.asdict(settings.user).items()},
        'layout': _layout_summary(settings.layout),
        'conditions': conditions,
    }
    if code:
        comparisons = _comparisons(results)
        summary.update({
            'title': "Deceptive maze as the author's code poses it: Q(lambda) with and without "
                     'human feedback (virtual user), per integration, and an oracle',
            'integrations': {c.label: c.integration for c in settings.conditions()
                             if c.integration is not None},
            'oracles': oracles, 'oracle_episodes': settings.oracle_episodes,
            'comparisons': comparisons,
            'claims': _code_claims(results, comparisons),
            'thesis': THESIS, 'author_code': THESIS_CODE,
        })
    else:
        summary.update({'claims': _claims(results), 'thesis': THESIS})
        if oracles:
            summary['oracles'] = oracles
    _write_json(out / 'summary.json', summary)
    _write_curves(out / 'curves.csv', results, progress=code)
    _save_runs(out / 'runs.npz', results)
    with atomic_open(out / 'table.md', 'wb', overwrite=True) as fh:
        fh.write(fig54_markdown(summary).encode())
    plot_fig54(summary, results, out / 'plot.png')
    plot_paths(results, settings.layout, out / 'paths.png', quick=settings.quick)
    return summary


def run_variants(out: Path, *, runs: int = 8, episodes: int = 200, seed: int = 0,
                 show_progress: bool = False) -> dict[str, Any]:
    """The integrations side by side, and an oracle: ``variants.json`` and ``variants.md``."""
    out.mkdir(parents=True, exist_ok=True)
    base = Fig54Settings(runs=runs, episodes=episodes, seed=seed)
    rows: dict[str, Any] = {}
    for i, (name, label, changes, oracle) in enumerate(VARIANTS):
        settings = dataclasses.replace(
            base, feedback=dataclasses.replace(base.feedback, **changes))
        tag = f'variant{i}'
        aset = None
        if oracle:
            shutil.rmtree(out / 'bags' / tag, ignore_errors=True)
            assert isinstance(settings.layout, MazeLayout)  # base is the text reading's
            aset = record_oracle(out / 'bags' / tag, settings.layout)
        res = run_condition(label, settings, out, show_progress, oracle=aset, tag=tag)
        m = _metrics(res.log, res.trap, res.progress)
        m.pop('first_goal_episode')
        rows[name] = {**m, 'seconds': res.seconds, 'applies': _apply_summary(res.applies),
                      'goal_rate_by_20': res.log.reached.reshape(runs, -1, 20).mean(
                          axis=(0, 2)).round(3).tolist() if episodes % 20 == 0 else None}
    summary = {'runs': runs, 'episodes': episodes, 'seed': seed, 'variants': rows,
               'feedback_config': to_flat_dict(base.feedback)}
    _write_json(out / 'variants.json', summary)
    lines = [f'{runs} runs x {episodes} episodes, seed {seed}; oracle feedback from episode '
             f'{base.user.sessions[0]} on.', '',
             '| variant | goal-reach rate, last 10% | runs that reached the goal | episodes at '
             'the goal | time in the trap, last 10% | progress along the true path, last 10% |',
             '|---|---|---|---|---|---|']
    for name, r in rows.items():
        lines.append(f'| {name} | {r["goal_rate_final"]:.2f} | {r["runs_reaching_goal"]} of '
                     f'{runs} | {r["goal_episodes"]} | {r["trap_fraction_final"]:.2f} | '
                     f'{r["progress_m_final"]:.1f} m |')
    with atomic_open(out / 'variants.md', 'wb', overwrite=True) as fh:
        fh.write(('\n'.join(lines) + '\n').encode())
    return summary


def main(argv: list[str] | None = None) -> int:
    """``python -m idrrl_learner.experiments.maze_feedback variants [--runs N] [--out DIR]``."""
    import argparse

    p = argparse.ArgumentParser(prog='python -m idrrl_learner.experiments.maze_feedback',
                                description='Fig 5.4 diagnostics: integrations and an oracle.')
    p.add_argument('what', choices=['variants'])
    p.add_argument('--runs', type=int, default=8)
    p.add_argument('--episodes', type=int, default=200)
    p.add_argument('--seed', type=int, default=0)
    p.add_argument('--out', type=Path, default=Path('results') / 'fig5.4-variants')
    args = p.parse_args(argv)
    summary = run_variants(args.out, runs=args.runs, episodes=args.episodes, seed=args.seed,
                           show_progress=True)
    print((args.out / 'variants.md').read_text())
    del summary
    return 0


def _integration_list(text: str | None, flag: str) -> tuple[str, ...] | None:
    """``'shaping,potential'`` -> ``('shaping', 'potential')``; ``'none'`` -> ``()``."""
    if text is None:
        return None
    parts = tuple(p.strip() for p in text.split(',') if p.strip())
    if parts == ('none',):
        return ()
    bad = [p for p in parts if p not in INTEGRATIONS]
    if not parts or bad or len(set(parts)) != len(parts):
        msg = (f'{flag} {text!r} is invalid: expected distinct comma-separated integrations '
               f'from {", ".join(INTEGRATIONS)}' + (", or 'none'" if flag.endswith('oracle')
                                                    else ''))
        raise ConfigError(msg)
    return parts


def run_from_cli(args: Any) -> int:
    """``idrrl-experiment fig5.4 | fig5.5 | maze-layout`` (the parsed arguments of ``cli``).

    ``--reading code`` runs fig5.4 in the code reading (:func:`code_settings`,
    ``--fig54-integrations`` / ``--fig54-oracle`` choose its conditions) into
    ``results/fig5.4-code`` and draws the code's maze for maze-layout
    (``results/maze-layout-code``); fig5.5 has one reading.
    """
    import sys

    from idrrl_learner.errors import IdrrlError

    reading = getattr(args, 'reading', 'text') or 'text'
    code = reading == 'code'
    out = args.out or Path('results') / (f'{args.name}-code' if code and args.name != 'fig5.5'
                                         else args.name)
    try:
        if args.name == 'maze-layout':
            layout = CODE_LAYOUT if code else DEFAULT_LAYOUT
            print(f'layout: {plot_layout(out / "maze-layout.png", layout)}')
            return 0
        if args.name == 'fig5.5':
            from idrrl_learner.experiments.personalized import fig55_markdown, run_fig55
            summary = run_fig55(out)
            print(f'{summary["figure"]}: {summary["title"]}')
            print(fig55_markdown(summary))
            print(f'summary: {out / "summary.json"}\nplot:    {out / "plot.png"}')
            return 0
        if code:
            base = code_settings(**QUICK_CODE) if args.quick else code_settings()
            changes: dict[str, Any] = {}
            chosen = _integration_list(getattr(args, 'fig54_integrations', None),
                                       '--fig54-integrations')
            if chosen is not None:
                changes['integrations'] = chosen
            oracle = _integration_list(getattr(args, 'fig54_oracle', None), '--fig54-oracle')
            if oracle is not None:
                changes['oracle'] = oracle
            base = dataclasses.replace(base, **changes)
        else:
            base = Fig54Settings(**QUICK) if args.quick else Fig54Settings()
            for flag in ('fig54_integrations', 'fig54_oracle'):
                if getattr(args, flag, None) is not None:
                    print(f'idrrl-experiment: error: --{flag.replace("_", "-")} is for the '
                          'code reading (--reading code)', file=sys.stderr)
                    return 2
        settings = dataclasses.replace(
            base, runs=args.runs if args.runs is not None else base.runs,
            episodes=args.episodes if args.episodes is not None else base.episodes,
            seed=args.seed, quick=bool(args.quick), direct=bool(args.with_direct_q))
        if settings.runs < 1 or settings.episodes < 1:
            print('idrrl-experiment: error: --runs and --episodes must be >= 1',
                  file=sys.stderr)
            return 2
        weight = getattr(args, 'fig54_weight', None)
        if weight is not None:
            if not (math.isfinite(weight) and weight > 0):
                print(f'idrrl-experiment: error: --fig54-weight {weight} is invalid: expected '
                      'a finite number > 0', file=sys.stderr)
                return 2
            settings = dataclasses.replace(settings, feedback=dataclasses.replace(
                settings.feedback, shaping_weight=weight))
        summary = run_fig54(settings, out)
    except IdrrlError as err:
        print(f'idrrl-experiment: error: {err}', file=sys.stderr)
        return 1
    print(f'{summary["figure"]}: {summary["title"]}')
    print(fig54_markdown(summary))
    for name in ('summary.json', 'curves.csv', 'table.md', 'plot.png', 'paths.png'):
        print(f'{name.split(".")[0] + ":":9s}{out / name}')
    return 0


if __name__ == '__main__':
    import sys as _sys

    _sys.exit(main())
