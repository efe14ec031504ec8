"""The protocol every domain follows, as the learner imports it (it lives in idrrl_common)."""

from __future__ import annotations

from idrrl_common.domain import DomainSpec, Env, VectorEnv

__all__ = ['DomainSpec', 'Env', 'VectorEnv']
