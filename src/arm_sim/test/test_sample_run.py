"""The in-process sample run records what the simulator node publishes, /arm/markers too."""

from __future__ import annotations

from pathlib import Path

from rosbags.highlevel import AnyReader

from arm_sim.markers import expected_marker_count
from arm_sim.sample_run import record_arm_run
from idrrl_interfaces import arm as ifc


def test_the_sample_run_has_the_markers_on_the_nodes_schedule(tmp_path: Path) -> None:
    run = record_arm_run(tmp_path, 'r', episodes=2, max_episode_steps=120, seed=3)
    episodes = sorted(p for p in run.iterdir() if p.is_dir())
    assert len(episodes) == 2
    for episode in episodes:
        with AnyReader([episode]) as reader:
            counts = {c.topic: c.msgcount for c in reader.connections}
            assert set(counts) == {t.name for t in ifc.TOPICS}
            steps = counts[ifc.REWARD] - 1  # the start state has a /reward too
            assert counts[ifc.MARKERS] == expected_marker_count(steps, 5)
            rewards, markers = [], []
            for conn, log_time, raw in reader.messages():
                if conn.topic in (ifc.REWARD, ifc.MARKERS):
                    msg = reader.deserialize(raw, conn.msgtype)
                    stamp = (msg.header.stamp if conn.topic == ifc.REWARD
                             else msg.markers[0].header.stamp)
                    ns = stamp.sec * 10**9 + stamp.nanosec
                    assert log_time == ns
                    (rewards if conn.topic == ifc.REWARD else markers).append(ns)
        # Every 5th state from the start, and the last one.
        assert markers == sorted({*rewards[::5], rewards[-1]})
