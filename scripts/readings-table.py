#!/usr/bin/env python3
"""Print the claim | thesis | text reading | code reading table of docs/reproduction.md.

Usage: scripts/readings-table.py [DIR]   (default: docs/results)

For every figure with both ``<name>.summary.json`` (the text reading) and
``<name>-code.summary.json`` (``idrrl-experiment NAME --reading code``) in DIR, one row per
claim: each reading's two compared means, Welch's p over the runs, the number of runs and
episodes, and whether the claim holds there. Claims are matched by their text, which both
readings share. A figure with only one reading gets a row with a dash in the other column.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

FIGURES = ('fig4.4', 'fig4.5', 'fig4.6', 'fig4.7', 'fig4.8', 'fig4.9', 'fig4.10', 'fig4.11',
           'fig4.16', 'fig4.18', 'ablation-switch')


def _cell(claim: dict | None, summary: dict | None) -> str:
    if claim is None or summary is None:
        return '-'
    p = claim.get('p')
    p_text = 'p = n/a' if p is None else f'p = {p:.2g}'
    verdict = '**holds**' if claim['holds'] else 'does not hold'
    return (f'{claim["a_mean"]:.4g} vs {claim["b_mean"]:.4g} ({claim["metric"]}), {p_text}, '
            f'{summary["runs"]} x {summary["episodes"]}: {verdict}')


def _load(path: Path) -> dict | None:
    return json.loads(path.read_text()) if path.is_file() else None


def table(root: Path) -> str:
    lines = ['| figure | claim (thesis) | text reading | code reading |', '|---|---|---|---|']
    for name in FIGURES:
        text = _load(root / f'{name}.summary.json')
        code = _load(root / f'{name}-code.summary.json')
        if text is None and code is None:
            continue
        base = code or text
        assert base is not None
        by_text = {c['text']: c for c in (text or {}).get('claims', [])}
        by_code = {c['text']: c for c in (code or {}).get('claims', [])}
        for claim_text in dict.fromkeys([*by_text, *by_code]):
            lines.append(f'| {base["figure"]} | {claim_text} | '
                         f'{_cell(by_text.get(claim_text), text)} | '
                         f'{_cell(by_code.get(claim_text), code)} |')
    return '\n'.join(lines)


def main(argv: list[str]) -> int:
    root = Path(argv[1]) if len(argv) > 1 else Path('docs/results')
    if not root.is_dir():
        print(f'readings-table: {root} is not a directory', file=sys.stderr)
        return 2
    print(table(root))
    return 0


if __name__ == '__main__':
    sys.exit(main(sys.argv))
