# Default parameters of `idrrl-bringup` (ros2 run idrrl_bringup idrrl-bringup): one file for
# the three nodes it starts, one ROS 2 params section per node (node name: ros__parameters).
# Each node gets the whole file (--ros-args --params-file FILE) and reads its own section.
#
# This default is a short demonstration: 5 episodes in lockstep, 2 of them Q-learning
# demonstrations, then IDRRL from d = 1, every episode recorded. It finishes in well under a
# minute. Copy it and change it for a real run (idrrl-bringup --params my_run.yaml):
# the thesis settings are the nodes' defaults (max_episode_steps 6000, demo_episodes 20, the
# arm's 2^18-row tile tables), see `learner --help` and src/arm_sim/config/arm_sim.yaml.
#
# Set by idrrl-bringup itself, after this file (so its options win): run_id of learner and
# recorder (--run-id, default the UTC start time; runs/<id> and bags/<id> then match),
# runs_root (--runs-root), bags_root (--bags-root), and max_episodes of arm_sim and learner
# (--episodes). Values given here for them are the defaults of those options. Unless this file
# sets it, bringup also gives the learner command_subscribers: 2 (hold commands until the
# simulator AND the recorder are matched, so that the first commands are recorded too).
# ROS parameters are typed: floating-point values need a decimal point (1.0, not 1).

arm_sim:
  ros__parameters:
    # One sim step per command: learning runs as fast as the learner answers.
    mode: lockstep
    ball_start: random
    seed: 0
    # 5 s of sim time at most; on the untrained arm the ball mostly falls within ~1-2 s.
    max_episode_steps: 500
    max_episodes: 5
    # Exit when max_episodes have ended, after the subscribers acknowledged the last messages
    # (so the recorder has the end of the last episode before bringup stops it).
    shutdown_when_done: true
    # Until the learner is up, the first state is re-published (same stamp) this often.
    lockstep_republish_s: 1.0

learner:
  ros__parameters:
    algo: idrrl
    reducer: pca
    # The first 2 episodes are acted by a full-space Q-learner; their states fit the reducer.
    demo_episodes: 2
    seed: 0
    max_episodes: 5
    # The learner's exit (status 0) at max_episodes is the end of the run for idrrl-bringup.
    shutdown_when_done: true
    runs_root: runs
    # Small tile tables for the demonstration: each per-episode checkpoint is ~10 MB instead of
    # ~150 MB with the arm defaults (2^18 rows); drop these lines for a real run.
    idrrl.q.tiles.memory_size: 16384
    drrl.q.tiles.memory_size: 16384
    q.tiles.memory_size: 16384

recorder:
  ros__parameters:
    bags_root: bags
    # Bag time (MCAP log time) is the messages' own sim time (header stamps; the recorder's
    # log_time: stamp), so the reel plays an episode at its simulated pace (98 steps = 0.98 s).
    # use_sim_time makes the recorder's clock sim time too: it is the clock the stamps are
    # compared with (a recorder lagging more than stamp_divergence_s is warned about).
    use_sim_time: true
    # How long a start event waits for its start state before it opens a partial episode.
    # idrrl-bringup makes the simulator begin only once the recorder is matched
    # (arm_sim start_subscribers), so both arrive together; 2 s also covers a simulator run
    # without it, whose first state the recorder may get only from the re-publication
    # (lockstep_republish_s) while the transient-local start event arrives at once.
    grace_s: 2.0
