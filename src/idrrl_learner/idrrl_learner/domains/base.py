"""The protocol every domain follows, as the learner imports it (it lives in idrrl_common)."""

from __future__ import annotations

from idrrl_common.domain import (
    DomainSpec,
    Env,
    VectorEnv,
    check_actions,
    check_can_step,
    check_reset_mask,
)

__all__ = ['DomainSpec', 'Env', 'VectorEnv', 'check_actions', 'check_can_step',
           'check_reset_mask']
