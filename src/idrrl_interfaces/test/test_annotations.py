"""The annotation contract: validation, the JSON document, atomic files, versions, snapshots."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import textwrap
from pathlib import Path
from typing import Any

import pytest

from idrrl_interfaces import annotations as an
from idrrl_interfaces.annotations import (
    ANNOTATION_FORMAT,
    ANNOTATION_VERSION,
    Annotation,
    AnnotationError,
    AnnotationSet,
    LatestSnapshots,
    dumps,
    load_annotations,
    loads,
    save_annotations,
)
from idrrl_learner.errors import IdrrlError

NOW = 1_717_000_000_123_456_789


def ann(i: int = 0, **kw: Any) -> Annotation:
    base: dict[str, Any] = dict(id=f'{i:032x}', run_id='run1', episode=2,
                                start_ns=1_000_000_000 + i, end_ns=1_500_000_000 + i,
                                reward=-1.0, created_ns=NOW, edited_ns=NOW + i)
    base.update(kw)
    return Annotation(**base)


def test_constants_of_the_contract() -> None:
    assert ANNOTATION_FORMAT == 'idrrl-annotations' and ANNOTATION_VERSION == 1
    assert an.ANNOTATIONS_FILE == 'annotations.json'
    assert an.ANNOTATION_TOPIC == '/reward_annotations'
    assert an.ANNOTATION_TYPE == 'std_msgs/msg/String' and an.ANNOTATION_QOS_DEPTH == 100
    assert issubclass(AnnotationError, IdrrlError)
    assert an.annotations_path('/data/bags/run1') == Path('/data/bags/run1/annotations.json')


def test_round_trip_keeps_every_field_exactly() -> None:
    aset = AnnotationSet('run1', 7, (ann(0), ann(1, reward=0.125, episode=0),
                                     ann(2, start_ns=5, end_ns=5, reward=3)))
    back = loads(dumps(aset))
    assert back == aset
    assert back.annotations[2].reward == 3.0 and isinstance(back.annotations[2].reward, float)
    doc = json.loads(dumps(aset))
    assert doc['format'] == ANNOTATION_FORMAT and doc['version'] == 1 and doc['revision'] == 7
    assert doc['annotations'][0] == {
        'id': '0' * 32, 'run_id': 'run1', 'episode': 2, 'start_ns': 1_000_000_000,
        'end_ns': 1_500_000_000, 'reward': -1.0, 'created_ns': NOW, 'edited_ns': NOW}
    # 64-bit nanoseconds survive (JSON integers, not doubles).
    big = ann(3, created_ns=2**63 - 1, edited_ns=2**63 - 1)
    assert loads(dumps(AnnotationSet('run1', 1, (big,)))).annotations[0].created_ns == 2**63 - 1


def test_new_ids_are_uuid4_hex_and_distinct() -> None:
    ids = {an.new_id() for _ in range(100)}
    assert len(ids) == 100
    assert all(len(i) == 32 and int(i, 16) >= 0 and i[12] == '4' for i in ids)


@pytest.mark.parametrize(('changes', 'match'), [
    ({'end_ns': 999_999_999}, 'end_ns 999999999 is before start_ns 1000000000'),
    ({'reward': math.nan}, 'reward must be a finite number, got nan'),
    ({'reward': math.inf}, 'reward must be a finite number, got inf'),
    ({'reward': True}, 'reward must be a finite number, got True'),
    ({'reward': '1'}, "reward must be a finite number, got '1'"),
    ({'start_ns': -1}, r'start_ns must be an integer in \[0, 2\*\*63\), got -1'),
    ({'start_ns': 1.5}, 'start_ns must be an integer'),
    ({'episode': -2}, 'episode must be an integer'),
    ({'created_ns': 2**63}, 'created_ns must be an integer'),
    ({'id': ''}, "annotation id must be 1-64 of"),
    ({'id': 'a b'}, "annotation id must be 1-64 of"),
    ({'run_id': '../x'}, "run_id must be 1-128"),
])
def test_invalid_annotations_are_refused_with_the_value(changes: dict[str, Any],
                                                        match: str) -> None:
    with pytest.raises(AnnotationError, match=match):
        ann(**changes)


def test_set_validation() -> None:
    with pytest.raises(AnnotationError, match='appears twice'):
        AnnotationSet('run1', 1, (ann(0), ann(0)))
    with pytest.raises(AnnotationError, match="is of run 'other', not of the set's run"):
        AnnotationSet('run1', 1, (ann(0, run_id='other'),))
    with pytest.raises(AnnotationError, match='revision must be an integer'):
        AnnotationSet('run1', -1)
    aset = AnnotationSet('run1', 0, [ann(2), ann(1, episode=0), ann(0)])  # a list is fine
    assert isinstance(aset.annotations, tuple)
    assert [a.id for a in aset.for_episode(2)] == [f'{0:032x}', f'{2:032x}']


@pytest.mark.parametrize(('doc', 'match'), [
    ('not json', 'not valid JSON'),
    ('[]', 'must be a JSON object, got list'),
    ('{"format": "idrrl-run-index", "version": 1}', "format 'idrrl-run-index', expected"),
    ('{"format": "idrrl-annotations", "version": "1"}', "version must be an integer >= 1"),
    ('{"format": "idrrl-annotations", "version": 2, "run_id": "r", "revision": 0, '
     '"annotations": []}', 'version 2 is newer than this reader'),
    ('{"format": "idrrl-annotations", "version": 1, "run_id": "r", "revision": 0, '
     '"annotations": {}}', '"annotations" must be a list'),
    ('{"format": "idrrl-annotations", "version": 1, "run_id": "r", "revision": 0, '
     '"annotations": [{"id": "a"}]}', r"annotation 'a' lacks \['run_id'"),
])
def test_malformed_documents_are_refused(doc: str, match: str) -> None:
    with pytest.raises(AnnotationError, match=match):
        loads(doc)


def test_unknown_extra_keys_are_ignored() -> None:
    doc = json.loads(dumps(AnnotationSet('run1', 3, (ann(0),))))
    doc['saved_by'] = 'a later tool'
    doc['annotations'][0]['note'] = 'extra'
    assert loads(json.dumps(doc)).annotations[0] == ann(0)


def test_file_round_trip_and_errors_name_the_path(tmp_path: Path) -> None:
    path = tmp_path / 'annotations.json'
    aset = AnnotationSet('run1', 4, (ann(0), ann(1)))
    save_annotations(path, aset)
    assert load_annotations(path) == aset
    assert path.read_text().endswith('\n') and '\n "annotations"' in path.read_text()
    newer = json.loads(path.read_text())
    newer['version'] = ANNOTATION_VERSION + 1
    path.write_text(json.dumps(newer))
    with pytest.raises(AnnotationError, match=f'{path}: annotation document version 2 is newer'):
        load_annotations(path)
    with pytest.raises(AnnotationError, match=f'cannot read annotation file {tmp_path}/nope'):
        load_annotations(tmp_path / 'nope.json')
    path.write_text('{"format": "idrrl-annotations", "vers')  # a half-written file
    with pytest.raises(AnnotationError, match='not valid JSON'):
        load_annotations(path)


def test_save_replaces_atomically_and_a_failed_rename_keeps_the_old_file(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / 'annotations.json'
    old = AnnotationSet('run1', 1, (ann(0),))
    save_annotations(path, old)

    def broken_replace(src: Any, dst: Any) -> None:
        raise OSError('disk full at the rename')

    monkeypatch.setattr(os, 'replace', broken_replace)
    with pytest.raises(OSError, match='disk full'):
        save_annotations(path, AnnotationSet('run1', 2, (ann(0), ann(1))))
    monkeypatch.undo()
    assert load_annotations(path) == old
    assert sorted(p.name for p in tmp_path.iterdir()) == ['annotations.json']  # no temp left


_CRASH_CHILD = textwrap.dedent('''
    import os, sys
    from idrrl_interfaces.annotations import Annotation, AnnotationSet, save_annotations
    def die(src, dst):
        os._exit(9)  # killed after the temp file is complete, before the rename
    os.replace = die
    a = Annotation('b' * 32, 'run1', 0, 1, 2, 0.5, 3, 3)
    save_annotations(sys.argv[1], AnnotationSet('run1', 9, (a,)))
''')


def test_a_crash_between_write_and_rename_leaves_the_old_file(tmp_path: Path) -> None:
    path = tmp_path / 'annotations.json'
    old = AnnotationSet('run1', 1, (ann(0),))
    save_annotations(path, old)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in sys.path if p))
    proc = subprocess.run([sys.executable, '-c', _CRASH_CHILD, str(path)], env=env,
                          timeout=60, check=False)
    assert proc.returncode == 9
    assert load_annotations(path) == old
    leftovers = [p.name for p in tmp_path.iterdir() if p.name != 'annotations.json']
    assert len(leftovers) == 1 and leftovers[0].endswith('.tmp')  # ignored by the reader


def test_latest_snapshots_keep_the_highest_revision_per_run() -> None:
    latest = LatestSnapshots()
    r3 = AnnotationSet('run1', 3, (ann(0), ann(1)))
    assert latest.offer(r3)
    assert not latest.offer(AnnotationSet('run1', 2, (ann(5),)))   # older: ignored
    assert not latest.offer(AnnotationSet('run1', 3, ()))          # same revision: ignored
    assert latest.get('run1') == r3
    r4 = AnnotationSet('run1', 4, (ann(1),))                       # ann 0 deleted
    assert latest.offer(r4)
    assert latest.offer(AnnotationSet('run2', 1, (ann(9, run_id='run2'),)))
    assert latest.runs() == ['run1', 'run2'] and len(latest) == 2
    assert [a.id for a in latest.annotations()] == [f'{1:032x}', f'{9:032x}']
    assert not latest.offer(r4)                                    # re-sending: idempotent


def test_edited_copies_refresh_the_edit_time_only() -> None:
    a = ann(0)
    b = a.edited(now_ns=NOW + 50, reward=0.5)
    assert (b.id, b.created_ns, b.edited_ns, b.reward) == (a.id, a.created_ns, NOW + 50, 0.5)
    with pytest.raises(AnnotationError, match=r"only \['end_ns', 'reward', 'start_ns'\]"):
        a.edited(now_ns=NOW, episode=3)
    with pytest.raises(AnnotationError, match='is before start_ns'):
        a.edited(now_ns=NOW, end_ns=0)
    assert a.contains(a.start_ns) and a.contains(a.end_ns) and not a.contains(a.end_ns + 1)
