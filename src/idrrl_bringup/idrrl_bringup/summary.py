"""The end summary of a bringup run: what it left on disk and how to look at it."""

from __future__ import annotations

import contextlib
import json
import shlex
from pathlib import Path

from idrrl_bringup.nodes import REEL_EXECUTABLE, REEL_PACKAGE
from idrrl_bringup.plan import RunPlan


def _shown(path: Path, cwd: Path) -> str:
    try:
        return str(path.relative_to(cwd))
    except ValueError:
        return str(path)


def _count_csv_rows(path: Path) -> int | None:
    if not path.is_file():
        return None
    from idrrl_learner.episode_log import latest_episodes

    try:
        return len(latest_episodes(path))
    except (OSError, ValueError):
        return None


def _bag_status(bag_dir: Path) -> str:
    if not bag_dir.is_dir():
        return 'not created'
    episodes = sorted(p for p in bag_dir.iterdir() if p.is_dir() and p.name.isdigit())
    unclosed = [p.name for p in episodes if not (p / 'metadata.yaml').is_file()]
    indexed: int | str = 'no'
    with contextlib.suppress(OSError, ValueError, TypeError, AttributeError):
        indexed = len(json.loads((bag_dir / 'index.json').read_text('utf-8'))['episodes'])
    text = f'{len(episodes)} episode bag(s), {indexed} in index.json'
    if unclosed:
        text += f'; NOT closed (no metadata.yaml): {", ".join(unclosed)}'
    return text


def summary_lines(plan: RunPlan, cwd: Path, reel: Path | None = None) -> list[str]:
    """What the run left on disk and how to look at it."""
    rows = _count_csv_rows(plan.episodes_csv)
    bags = _shown(plan.bag_dir, cwd)
    lines = [
        f'run {plan.run_id}',
        f'  run directory:  {_shown(plan.run_dir, cwd)}'
        + ('' if plan.run_dir.is_dir() else '  (not created)'),
        f'  learning curve: {_shown(plan.episodes_csv, cwd)}'
        + (f'  ({rows} episode row(s))' if rows is not None else '  (missing)'),
        f'  bags:           {bags}  ({_bag_status(plan.bag_dir)})',
        f'  annotate:       ros2 run {REEL_PACKAGE} {REEL_EXECUTABLE} {shlex.quote(bags)}',
    ]
    repo = _checkout_of(reel)
    if repo is not None:
        # A full path to the installed script fails from a plain shell (its packages are not
        # on the path): name the two ways that work in this checkout.
        quoted = shlex.quote(bags)
        where = 'this checkout' if repo.resolve() == cwd.resolve() else _shown(repo, cwd)
        lines.append(f'                  (in {where}: make reel RUN={quoted}, or '
                     f'source scripts/activate, then reel {quoted})')
    elif reel is not None:
        lines.append(f'                  (without the ros2 CLI: {shlex.quote(str(reel))} '
                     f'{shlex.quote(bags)})')
    return lines


def _checkout_of(reel: Path | None) -> Path | None:
    """The repository whose workspace installed ``reel`` (``REPO/ros2_ws/install/...``) if it
    has scripts/activate, else None."""
    if reel is None:
        return None
    for parent in reel.parents:
        if parent.name == 'ros2_ws' and (parent.parent / 'scripts' / 'activate').is_file():
            return parent.parent
    return None

