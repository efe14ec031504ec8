"""idrrl_common.testing.fuzz_examples: the fuzz tests' example counts, scaled for the dev loop."""

from __future__ import annotations

import pytest

from idrrl_common.testing import FUZZ_SCALE_ENV, fuzz_examples


def test_the_full_count_unless_a_scale_is_set(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(FUZZ_SCALE_ENV, raising=False)
    assert fuzz_examples(800) == 800
    monkeypatch.setenv(FUZZ_SCALE_ENV, ' ')
    assert fuzz_examples(800) == 800
    monkeypatch.setenv(FUZZ_SCALE_ENV, '0.25')
    assert fuzz_examples(800) == 200
    assert fuzz_examples(3) == 1      # rounded, and never below one example
    assert fuzz_examples(1) == 1
    monkeypatch.setenv(FUZZ_SCALE_ENV, '1')
    assert fuzz_examples(700) == 700


@pytest.mark.parametrize('bad', ['0', '-0.5', '1.5', 'quarter', 'nan', 'inf'])
def test_a_scale_outside_0_1_is_named(monkeypatch: pytest.MonkeyPatch, bad: str) -> None:
    monkeypatch.setenv(FUZZ_SCALE_ENV, bad)
    with pytest.raises(ValueError, match=rf"{FUZZ_SCALE_ENV}='{bad}' is invalid: expected a "
                                         r'number in \(0, 1\]'):
        fuzz_examples(800)
