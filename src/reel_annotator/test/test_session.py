"""Where annotations are saved for each kind of opened path, and the session's autosave."""

from __future__ import annotations

import shutil
from pathlib import Path
from types import SimpleNamespace

import pytest

from idrrl_interfaces.annotations import ANNOTATIONS_FILE, load_annotations
from reel_annotator.bagmodel import open_path
from reel_annotator.session import AnnotationSession, AnnotationTarget, annotation_target


def test_a_run_and_its_episodes_share_the_run_file(run_dir: Path) -> None:
    source = open_path(run_dir)
    bag = source.open_episode(1)
    assert annotation_target(source, bag) == AnnotationTarget('run', run_dir / ANNOTATIONS_FILE)
    alone = open_path(run_dir / '00001')  # the episode directory opened on its own
    assert annotation_target(None, alone) == AnnotationTarget('run', run_dir / ANNOTATIONS_FILE)
    mcap = next((run_dir / '00001').glob('*.mcap'))
    assert annotation_target(None, open_path(mcap)).path == run_dir / ANNOTATIONS_FILE
    for b in (bag, alone):
        b.close()


def test_a_lone_bag_gets_a_file_beside_it(tmp_path: Path, run_dir: Path) -> None:
    lone = Path(shutil.copytree(run_dir / '00002', tmp_path / 'my bag'))
    target = annotation_target(None, open_path(lone))
    assert target.path == tmp_path / 'my bag.annotations.json'
    assert target.run_id == 'my_bag'  # a valid run id made from the directory name
    loose = tmp_path / 'loose.mcap'
    shutil.copy(next(lone.glob('*.mcap')), loose)
    assert annotation_target(None, SimpleNamespace(path=loose, run_id=None)).path == \
        tmp_path / 'loose.mcap.annotations.json'


def test_open_and_close_without_edits_writes_nothing(tmp_path: Path) -> None:
    session = AnnotationSession(AnnotationTarget('r', tmp_path / ANNOTATIONS_FILE),
                                debounce_s=0.0)
    session.close()
    assert not (tmp_path / ANNOTATIONS_FILE).exists()


def test_the_first_change_is_saved_and_later_ones_too(tmp_path: Path) -> None:
    path = tmp_path / ANNOTATIONS_FILE
    saved = []
    session = AnnotationSession(AnnotationTarget('r', path), debounce_s=0.0,
                                on_saved=saved.append)
    ann = session.store.add(0, 10, 20, 1.0)
    assert [a.id for a in load_annotations(path).annotations] == [ann.id]
    session.store.update(ann.id, reward=-1.0)
    assert load_annotations(path).annotations[0].reward == -1.0
    assert [s.revision for s in saved] == [1, 2]
    session.close()
    again = AnnotationSession(AnnotationTarget('r', path))
    assert again.store.get(ann.id).reward == -1.0 and again.load_error is None
    again.close()


@pytest.mark.parametrize(('text', 'why'), [
    ('{"format": "idrrl-annotations", "version": 7, "run_id": "r", "revision": 0, '
     '"annotations": []}', 'newer than this reader'),
    ('{not json', 'not valid JSON'),
    ('{"format": "idrrl-annotations", "version": 1, "run_id": "other", "revision": 0, '
     '"annotations": []}', "of run 'other'"),
])
def test_an_unloadable_file_is_never_overwritten(tmp_path: Path, text: str, why: str) -> None:
    path = tmp_path / ANNOTATIONS_FILE
    path.write_text(text)
    session = AnnotationSession(AnnotationTarget('r', path), debounce_s=0.0)
    assert session.load_error is not None and why in session.load_error
    session.store.add(0, 1, 2, 1.0)
    assert not session.save_now()
    session.close()
    assert path.read_text() == text
