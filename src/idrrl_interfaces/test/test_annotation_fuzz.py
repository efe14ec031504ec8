"""Fuzzing the annotation parsers (hypothesis): the file parser (load_annotations) and the
topic-message parser (loads, as the learner and create_annotation_subscription call it) raise
nothing but AnnotationError, never hang, and what they accept round-trips.

About 2,000 cases of hostile input (and 200 of valid sets), derandomized (the same cases
every run, no example database), each test under a hard time limit.
"""

from __future__ import annotations

import json
import math
import tempfile
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from idrrl_common.testing import fuzz_examples
from idrrl_interfaces.annotations import (
    Annotation,
    AnnotationError,
    AnnotationSet,
    dumps,
    file_text,
    load_annotations,
    loads,
)

FUZZ = settings(max_examples=fuzz_examples(800), deadline=None, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])

RUN = 'r1'
HUGE = '<5000 digits>'
VALID_ANN = {'id': 'a0', 'run_id': RUN, 'episode': 0, 'start_ns': 10, 'end_ns': 20,
             'reward': -1.0, 'created_ns': 1, 'edited_ns': 2}
VALID = {'format': 'idrrl-annotations', 'version': 1, 'run_id': RUN, 'revision': 3,
         'annotations': [VALID_ANN]}

# Any JSON value, with the numbers and strings that hurt: huge and negative integers,
# non-finite floats (json.dumps writes NaN/Infinity), long digit strings, odd unicode.
_scalars = st.one_of(
    st.none(), st.booleans(),
    st.integers(), st.integers(min_value=2**62, max_value=2**70),
    st.sampled_from([2**63 - 1, 2**63, -(2**63), 10**19, 10**4299, -(10**4299)]),
    st.just(HUGE),  # becomes a 5,000-digit integer literal in the text
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=40), st.sampled_from(['', RUN, 'a0', '../x', '9' * 5000, '\ud800']),
)
json_values = st.recursive(
    _scalars,
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=10), inner,
                                                                  max_size=4),
    max_leaves=12)


@st.composite
def mutated_documents(draw: st.DrawFn) -> Any:
    """A valid document with some fields replaced, removed or added (also in annotations)."""
    doc: dict[str, Any] = json.loads(json.dumps(VALID))
    anns = [dict(VALID_ANN, id=f'a{i}') for i in range(draw(st.integers(0, 3)))]
    doc['annotations'] = anns
    for target in [doc, *anns]:
        for key in draw(st.lists(st.sampled_from(sorted(target) + ['extra']), max_size=3)):
            action = draw(st.sampled_from(['replace', 'delete']))
            if action == 'delete':
                target.pop(key, None)
            else:
                target[key] = draw(json_values)
    if draw(st.booleans()):
        return doc
    return draw(st.one_of(st.just(doc), json_values, st.lists(st.just(doc), max_size=2)))


def _to_text(doc: Any) -> str:
    """``json.dumps`` with each :data:`HUGE` string written as a 5,000-digit integer."""
    return json.dumps(doc).replace(json.dumps(HUGE), '9' * 5000)


def _check(text: str | bytes) -> None:
    try:
        aset = loads(text)
    except AnnotationError as err:
        assert str(err)  # says something
        assert len(str(err)) < 2000  # and does not quote megabytes of input
        return
    assert isinstance(aset, AnnotationSet)
    assert loads(dumps(aset)) == aset
    for ann in aset.annotations:
        assert math.isfinite(ann.reward) and 0 <= ann.start_ns <= ann.end_ns < 2**63


@pytest.mark.timeout(60)
@FUZZ
@given(mutated_documents())
def test_the_message_parser_takes_mutated_documents(doc: Any) -> None:
    _check(_to_text(doc))


_valid_text = json.dumps(VALID)


@st.composite
def corrupted_texts(draw: st.DrawFn) -> str | bytes:
    """The valid message cut, spliced with garbage or bytes flipped; or any text/bytes."""
    kind = draw(st.sampled_from(['cut', 'splice', 'flip', 'text', 'bytes', 'nest']))
    if kind == 'cut':
        return _valid_text[:draw(st.integers(0, len(_valid_text)))]
    if kind == 'splice':
        at = draw(st.integers(0, len(_valid_text)))
        junk = draw(st.text(max_size=30) | st.sampled_from(['9' * 5000, 'NaN', '1e999',
                                                               '-0', '[' * 10_000, '"\\ud800"']))
        return _valid_text[:at] + junk + _valid_text[at + draw(st.integers(0, 5)):]
    if kind == 'flip':
        data = bytearray(_valid_text.encode())
        for _ in range(draw(st.integers(1, 4))):
            data[draw(st.integers(0, len(data) - 1))] = draw(st.integers(0, 255))
        return bytes(data)
    if kind == 'nest':
        depth = draw(st.integers(1, 200_000))
        return '[' * depth + ']' * draw(st.integers(0, depth))
    if kind == 'text':
        return draw(st.text(max_size=200))
    return draw(st.binary(max_size=200))


@pytest.mark.timeout(60)
@FUZZ
@given(corrupted_texts())
def test_the_message_parser_takes_corrupted_text_and_bytes(text: str | bytes) -> None:
    _check(text)


@pytest.mark.timeout(60)
@settings(FUZZ, max_examples=fuzz_examples(400))
@given(st.one_of(corrupted_texts(), mutated_documents().map(_to_text)))
def test_the_file_parser_takes_the_same_and_names_the_file(data: str | bytes) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / 'annotations.json'
        path.write_bytes(data if isinstance(data, bytes) else
                         data.encode('utf-8', 'surrogatepass'))
        try:
            aset = load_annotations(path)
        except AnnotationError as err:
            assert str(path) in str(err)
            return
        assert loads(dumps(aset)) == aset


_ints = st.integers(min_value=0, max_value=2**63 - 1)
valid_annotations = st.builds(
    lambda i, ep, a, b, r, c, e: Annotation(i, RUN, ep, min(a, b), max(a, b), r, c, e),
    st.from_regex(r'[A-Za-z0-9_-]{1,64}', fullmatch=True), _ints, _ints, _ints,
    st.floats(min_value=-1e6, max_value=1e6, allow_nan=False), _ints, _ints)


@pytest.mark.timeout(60)
@settings(FUZZ, max_examples=fuzz_examples(200))
@given(st.lists(valid_annotations, max_size=5, unique_by=lambda a: a.id), _ints)
def test_the_file_text_is_the_document(anns: list[Annotation], revision: int) -> None:
    aset = AnnotationSet(RUN, revision, tuple(anns))
    text = file_text(aset)
    assert json.loads(text) == json.loads(dumps(aset))
    assert loads(text) == aset
