"""Bounds of the annotation document: numbers, counts and sizes are refused with an
AnnotationError that names the limit, quickly, on the file and on the topic path (loads,
load_annotations, the learner's LiveFeedback worker)."""

from __future__ import annotations

import json
import time
from pathlib import Path

import pytest

from idrrl_interfaces import annotations as A
from idrrl_interfaces.annotations import (
    MAX_ABS_REWARD,
    MAX_ANNOTATIONS,
    MAX_DOCUMENT_BYTES,
    Annotation,
    AnnotationError,
    AnnotationSet,
    brief,
    dumps,
    load_annotations,
    loads,
    save_annotations,
)
from idrrl_learner.domains import make_env
from idrrl_learner.feedback import FeedbackConfig, FeedbackSourceError
from idrrl_learner.feedback_live import LiveFeedback

RUN = 'r1'
NS = 1_000_000_000


def _ann_json(i: int, run: str = RUN) -> dict[str, object]:
    return {'id': f'a{i}', 'run_id': run, 'episode': 0, 'start_ns': NS + i,
            'end_ns': NS + i + 10, 'reward': -1.0, 'created_ns': 1, 'edited_ns': 1}


def _doc(revision: object = 1, anns: list[dict[str, object]] | None = None) -> dict[str, object]:
    return {'format': 'idrrl-annotations', 'version': 1, 'run_id': RUN, 'revision': revision,
            'annotations': [_ann_json(0)] if anns is None else anns}


def _huge_int_text(digits: int = 5000) -> str:
    """A ~5 KB message: a valid document whose revision has ``digits`` digits."""
    return json.dumps(_doc()).replace('"revision": 1', '"revision": ' + '9' * digits)


def test_a_5000_digit_revision_is_an_annotation_error_that_says_so() -> None:
    text = _huge_int_text()
    assert 5000 < len(text.encode()) < 6000
    with pytest.raises(AnnotationError, match=r'integer of 5000 digits is out of range') as err:
        loads(text)
    assert len(str(err.value)) < 300  # the message does not quote the 5,000 digits
    with pytest.raises(AnnotationError, match='integer of 5000 digits'):
        loads(text.encode())
    # Just beyond 2**63 - 1 and negative ones are refused by the range check, named.
    with pytest.raises(AnnotationError, match=r'revision must be an integer in \[0, 2\*\*63\)'):
        loads(json.dumps(_doc(revision=2**63)))
    with pytest.raises(AnnotationError, match='revision must be an integer'):
        loads(json.dumps(_doc(revision=-1)))
    assert loads(json.dumps(_doc(revision=2**63 - 1))).revision == 2**63 - 1


def test_a_file_with_a_5000_digit_revision_names_the_file(tmp_path: Path) -> None:
    path = tmp_path / 'annotations.json'
    path.write_text(_huge_int_text())
    with pytest.raises(AnnotationError, match=f'annotation file {path}: .*5000 digits'):
        load_annotations(path)


@pytest.mark.parametrize('constant', ['NaN', 'Infinity', '-Infinity'])
def test_non_finite_json_constants_are_refused(constant: str) -> None:
    text = json.dumps(_doc()).replace('-1.0', constant)
    with pytest.raises(AnnotationError, match=f'{constant} is not a number'):
        loads(text)


def test_rewards_are_bounded() -> None:
    ok = Annotation('a', RUN, 0, 1, 2, MAX_ABS_REWARD, 1, 1)
    assert ok.reward == MAX_ABS_REWARD
    for bad in (MAX_ABS_REWARD * 1.000001, -2e6, 10**300, 1e308):
        with pytest.raises(AnnotationError, match=r'reward must lie in \[-1e\+06, 1e\+06\]'):
            Annotation('a', RUN, 0, 1, 2, bad, 1, 1)
    with pytest.raises(AnnotationError, match='reward must lie in'):
        loads(json.dumps(_doc()).replace('-1.0', '1e7'))
    with pytest.raises(AnnotationError, match='reward must be a finite number'):
        loads(json.dumps(_doc()).replace('-1.0', '1e999'))  # parses to inf


def test_the_number_of_annotations_is_bounded() -> None:
    anns = tuple(Annotation(f'a{i}', RUN, 0, i, i, 1.0, 1, 1) for i in range(MAX_ANNOTATIONS))
    full = AnnotationSet(RUN, 1, anns)
    assert loads(dumps(full)) == full  # the cap itself is fine, and fits the size limit
    assert len(dumps(full, indent=1).encode()) < MAX_DOCUMENT_BYTES
    extra = Annotation('x', RUN, 0, 1, 1, 1.0, 1, 1)
    with pytest.raises(AnnotationError, match=r'10,001 annotations, more than the 10,000'):
        AnnotationSet(RUN, 1, (*anns, extra))
    doc = _doc(anns=[_ann_json(i) for i in range(MAX_ANNOTATIONS + 1)])
    with pytest.raises(AnnotationError, match=r'the document has 10,001 annotations'):
        loads(json.dumps(doc))


def test_the_longest_valid_set_fits_the_document_limit() -> None:
    run = 'R' * 128
    anns = tuple(Annotation('i' * 60 + f'{k:04d}', run, 2**63 - 1, 2**63 - 2, 2**63 - 1,
                            -0.1234567890123456, 2**63 - 1, 2**63 - 1)
                 for k in range(MAX_ANNOTATIONS))
    text = dumps(AnnotationSet(run, 2**63 - 1, anns), indent=1)
    assert len(text.encode()) < MAX_DOCUMENT_BYTES


def test_documents_over_the_size_limit_are_refused_before_parsing() -> None:
    big = '{"format": "idrrl-annotations", "pad": "' + 'x' * MAX_DOCUMENT_BYTES + '"}'
    t0 = time.perf_counter()
    for text in (big, big.encode()):
        with pytest.raises(AnnotationError, match=r'over the limit of 8,388,608 bytes'):
            loads(text)
    # Fewer characters than the limit, more UTF-8 bytes than it.
    wide = '{"pad": "' + '\u20ac' * (MAX_DOCUMENT_BYTES // 3 + 1) + '"}'
    assert len(wide) < MAX_DOCUMENT_BYTES
    with pytest.raises(AnnotationError, match='over the limit'):
        loads(wide)
    assert time.perf_counter() - t0 < 2.0
    with pytest.raises(AnnotationError, match='must be JSON text, got int'):
        loads(5)  # type: ignore[arg-type]


def _valid_file_of(path: Path, target_bytes: int) -> int:
    """A valid annotation file of at least ``target_bytes`` (many annotations), made fast."""
    one = json.dumps(_ann_json(0), indent=1)
    count = target_bytes // len(one) + 1
    body = ',\n'.join(one.replace('"a0"', f'"a{i}"') for i in range(count))
    path.write_text('{"format": "idrrl-annotations", "version": 1, "run_id": "r1", '
                    f'"revision": 4, "annotations": [\n{body}\n]}}\n')
    return count


def test_a_50_mb_file_is_refused_at_once_naming_the_limit(tmp_path: Path) -> None:
    path = tmp_path / 'annotations.json'
    count = _valid_file_of(path, 50 * 1024 * 1024)
    assert path.stat().st_size >= 50 * 1024 * 1024 and count > MAX_ANNOTATIONS
    t0 = time.perf_counter()
    with pytest.raises(AnnotationError, match=rf'annotation file {path} is [0-9,]+ bytes, '
                                               r'over the limit of 8,388,608'):
        load_annotations(path)
    assert time.perf_counter() - t0 < 1.0  # it reads at most the limit


def test_save_refuses_what_it_could_not_read_back(tmp_path: Path,
                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / 'annotations.json'
    aset = AnnotationSet(RUN, 1, (Annotation('a', RUN, 0, 1, 2, 1.0, 1, 1),))
    monkeypatch.setattr(A, 'MAX_DOCUMENT_BYTES', 100)
    with pytest.raises(AnnotationError, match='would be .* over the limit of 100 bytes'):
        save_annotations(path, aset)
    assert not path.exists()


def test_brief_never_fails_and_stays_short() -> None:
    assert brief(10**5000).startswith('an integer of 16610 bits')
    assert len(brief('x' * 10_000)) < 100
    assert brief(-1) == '-1'


def _source(run_id: str, episode: int) -> object:
    msg = f'unknown episode {episode} of run {run_id!r}'
    raise FeedbackSourceError('unknown_episode', msg)


def test_the_learner_worker_counts_hostile_messages_as_malformed_not_internal() -> None:
    lines: list[tuple[str, str]] = []
    spec = make_env('mc3d', max_episode_steps=50).spec  # type: ignore[attr-defined]
    live = LiveFeedback(spec, FeedbackConfig(variables='0', width=0.1), _source, runs=[RUN],
                        log=lambda level, text: lines.append((level, text)),
                        warn_period_s=0.0)
    try:
        live.offer(_huge_int_text())  # the 5 KB message with a 5,000-digit integer
        live.offer('x' * (MAX_DOCUMENT_BYTES + 1))
        live.offer(b'\xff\xfe\x00garbage')
        live.offer(json.dumps(_doc(revision=3)))  # the worker is still alive
        assert live.wait_idle(30.0)
        assert live.drops['malformed'] == 3 and live.drops['internal_error'] == 0
        assert live.applied == 1
        warnings = [t for level, t in lines if level == 'warning']
        assert any('5000 digits' in t for t in warnings)
        assert all(len(t) < 1000 for t in warnings)
        ready = live.take_ready()
        assert ready is not None and ready.report.revision == 3
    finally:
        live.close()
