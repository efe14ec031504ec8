"""Spinning a node until it is done or shut down, as the learner imports it (idrrl_common)."""

from __future__ import annotations

from idrrl_common.spin import spin_until_shutdown

__all__ = ['spin_until_shutdown']
