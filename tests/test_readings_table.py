"""scripts/readings-table.py: one row per claim, both readings side by side."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[1] / 'scripts' / 'readings-table.py'


def _module():
    spec = importlib.util.spec_from_file_location('readings_table', SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _summary(runs: int, episodes: int, claims: list[tuple[str, float, float, float, bool]]):
    return {'figure': 'Fig 4.5', 'runs': runs, 'episodes': episodes,
            'claims': [{'text': t, 'metric': 'auc', 'a_mean': a, 'b_mean': b, 'p': p,
                        'holds': h} for t, a, b, p, h in claims]}


def test_both_readings_of_a_claim_share_a_row(tmp_path: Path) -> None:
    (tmp_path / 'fig4.5.summary.json').write_text(json.dumps(_summary(
        20, 1000, [('IDRRL faster', -587.1, -749.1, 1.4e-11, True)])))
    (tmp_path / 'fig4.5-code.summary.json').write_text(json.dumps(_summary(
        20, 400, [('IDRRL faster', -1904.7, -730.9, 9.7e-40, False),
                  ('only in code', 1.0, 2.0, None, False)])))
    rows = _module().table(tmp_path).splitlines()
    assert len(rows) == 4
    assert '-587.1 vs -749.1 (auc), p = 1.4e-11, 20 x 1000: **holds**' in rows[2]
    assert '-1905 vs -730.9 (auc), p = 9.7e-40, 20 x 400: does not hold' in rows[2]
    assert rows[3].startswith('| Fig 4.5 | only in code | - |') and 'p = n/a' in rows[3]


def test_a_missing_directory_is_an_error(tmp_path: Path, capsys) -> None:
    assert _module().main(['x', str(tmp_path / 'nope')]) == 2
    assert 'not a directory' in capsys.readouterr().err
