"""A resumed run continues the simulator's sequence of start states (issue 14): the simulator
started at ``first_episode`` k gives episode k the start an uninterrupted run gives it."""

from __future__ import annotations

import numpy as np
import pytest

from arm_sim.sim_core import MAX_FIRST_EPISODE, STATUS_START, SimConfig, SimCore, Snapshot
from idrrl_common.errors import ConfigError


def starts(core: SimCore, episodes: int, action: int = 0) -> dict[int, np.ndarray]:
    """Episode number -> start state (joints and ball) of the next ``episodes`` episodes."""
    out: dict[int, np.ndarray] = {}

    def keep(items: list[object]) -> None:
        for o in items:
            if isinstance(o, Snapshot) and o.status == STATUS_START:
                out[o.episode] = np.array(o.joint_positions_rad + o.joint_velocities_rad_s
                                          + o.ball_position_m + o.ball_velocity_m_s)

    keep(core.begin() if not core.started else [])
    while len(out) < episodes:
        keep(core.reset())   # what happens within an episode does not touch the starts
    return out


@pytest.mark.parametrize(('task', 'ball_start'), [('text', 'random'), ('code', 'random'),
                                                  ('text', 'middle')])
def test_resumed_simulators_continue_the_starts_of_an_uninterrupted_run(task: str,
                                                                        ball_start: str) -> None:
    uninterrupted = starts(SimCore(SimConfig(task=task, ball_start=ball_start, seed=11)), 60)
    # The same run, interrupted after episodes 20 and 45 and resumed each time.
    resumed: dict[int, np.ndarray] = {}
    for first, count in ((1, 20), (21, 25), (46, 15)):
        core = SimCore(SimConfig(task=task, ball_start=ball_start, seed=11,
                                 first_episode=first))
        got = starts(core, count)
        assert sorted(got) == list(range(first, first + count))  # numbered on
        resumed.update(got)
    assert sorted(resumed) == sorted(uninterrupted)
    for k in uninterrupted:
        np.testing.assert_array_equal(resumed[k], uninterrupted[k], err_msg=f'episode {k}')
    if ball_start == 'random':
        # ... and not the first episodes' starts again (what a resume used to replay).
        assert not np.array_equal(resumed[21], uninterrupted[1])


def test_stepping_does_not_move_the_sequence_of_starts() -> None:
    """Episode k's start does not depend on how long the earlier episodes ran."""
    core = SimCore(SimConfig(seed=3, max_episode_steps=7))
    outputs = core.begin()
    while core.episode < 6:
        outputs += core.step(core.episode % 8)
    stepped = {o.episode: o.ball_position_m for o in outputs
               if isinstance(o, Snapshot) and o.status == STATUS_START}
    fresh = SimCore(SimConfig(seed=3, first_episode=6))
    snap = next(o for o in fresh.begin() if isinstance(o, Snapshot))
    assert snap.episode == 6 and snap.ball_position_m == stepped[6]


def test_first_episode_is_validated() -> None:
    for bad in (0, -3, MAX_FIRST_EPISODE + 1, 2.0, True):
        with pytest.raises(ConfigError, match='parameter first_episode'):
            SimConfig(first_episode=bad)  # type: ignore[arg-type]


def test_the_node_starts_at_first_episode(context: object) -> None:
    from rclpy.parameter import Parameter

    from arm_sim import node as arm_sim_node

    node = arm_sim_node.ArmSimNode(context=context, parameter_overrides=[
        Parameter('first_episode', value=5), Parameter('seed', value=11)])
    try:
        assert node.core.episode == 5 and node.core.latest is not None
        expected = starts(SimCore(SimConfig(seed=11)), 5)[5]
        latest = node.core.latest
        np.testing.assert_array_equal(
            np.array(latest.joint_positions_rad + latest.joint_velocities_rad_s
                     + latest.ball_position_m + latest.ball_velocity_m_s), expected)
    finally:
        node.destroy_node()
