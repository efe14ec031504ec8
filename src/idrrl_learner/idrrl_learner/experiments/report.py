"""Markdown tables from ``summary.json`` files: per-condition numbers and the thesis claims."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any


def condition_table(summary: dict[str, Any]) -> str:
    """One row per condition: mean return (all / first 20% / last 10% of episodes) +- SEM."""
    lines = ['| condition | mean return, all episodes | first 20% | last 10% | '
             'goal rate, last 10% | final d | agent-steps/s |',
             '|---|---|---|---|---|---|---|']
    for label, c in summary['conditions'].items():
        lines.append(
            f'| {label} | {c["auc_mean"]:.1f} ± {c["auc_sem"]:.1f} | '
            f'{c["early_mean"]:.1f} ± {c["early_sem"]:.1f} | '
            f'{c["final_mean"]:.1f} ± {c["final_sem"]:.1f} | {c["goal_rate_final"]:.2f} | '
            f'{c["final_dim_mean"]:.2f} | {c["steps_per_second"]:,.0f} |')
    return '\n'.join(lines)


def claims_table(summary: dict[str, Any]) -> str:
    """One row per thesis claim: measured means, Welch p-value, and whether it holds here."""
    lines = ['| thesis claim | metric | measured (A vs B) | Welch p | holds here |',
             '|---|---|---|---|---|']
    for c in summary['claims']:
        lines.append(
            f'| {c["text"]} | {c["metric"]} | {c["a"]}: {c["a_mean"]:.1f} vs '
            f'{c["b"]}: {c["b_mean"]:.1f} | {c["p"]:.3g} | '
            f'{_verdict(c)} |')
    return '\n'.join(lines)


def _verdict(claim: dict[str, Any]) -> str:
    """yes / **no**, or a quick run's 'quick: not a test of the claim' beside what it saw."""
    seen = 'yes' if claim['holds'] else 'no'
    return f'{claim["verdict"]} ({seen})' if 'verdict' in claim else (
        'yes' if claim['holds'] else '**no**')


def experiment_markdown(summary: dict[str, Any]) -> str:
    head = (f'### {summary["figure"]}: {summary["title"]}\n\n'
            f'{summary["runs"]} runs x {summary["episodes"]} episodes, seed '
            f'{summary["seed"]}, episodes truncated at {summary["max_episode_steps"]} steps'
            f'{" (quick mode)" if summary["quick"] else ""}.\n')
    return f'{head}\n{condition_table(summary)}\n\n{claims_table(summary)}\n'


def write_table(summary_path: Path, out: Path) -> Path:
    summary = json.loads(Path(summary_path).read_text())
    out.write_text(experiment_markdown(summary))
    return out
