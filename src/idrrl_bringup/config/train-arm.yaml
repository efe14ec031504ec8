# `make train`: train the arm through the live graph until its greedy policy balances the ball
# for 60 s from every start of the fixed set, restarting with the next seed when a run stalls.
#
# idrrl-train --params src/idrrl_bringup/config/train-arm.yaml --run-id ID   (runs/ID-seed0, ...)
# (one attempt alone: idrrl-bringup --params src/idrrl_bringup/config/train-arm.yaml --run-id ID)
#
# The task is the author's code's (docs/reproduction.md, "Fig 4.11 in the code reading"): 5
# joints, 9 state variables, 11 actions with the no-op, 100 s episodes. The learner is the one
# that balances best in process (docs/reproduction.md, "Beyond the thesis: what the code's
# Q-learner lacks"): Q-learning as the author coded it (32 tilings at absolute widths, U[0, 1/32]
# initial values) plus, beyond the thesis, its own estimates of the 5 joint speeds the code's
# state leaves out (speed_estimates, tiled at 0.0125 rad/s): in process 7 of 10 runs balance
# 60 s from all 5 starts after 250 episodes, against 1 of 10 without.
# Every eval.every episodes the learner runs its greedy policy
# in process from the task's 5 fixed starts and appends the balance times to
# runs/ID/evaluations.csv; the run ends at the first evaluation in which all 5 reach 60 s, or
# gives up when 2 evaluations in a row have not raised the number of starts that balance (the
# 3 seeds in 10 that lock into a push at a start never recovered in process; idrrl-train then
# runs the next seed). Afterwards: idrrl-evaluate runs/ID --curve (balance time per start,
# runs/ID/learning.png); idrrl-train runs it on the run that balances.

arm_sim:
  ros__parameters:
    task: code
    noop: true
    mode: lockstep
    ball_start: random
    seed: 0
    max_episode_steps: 10000
    shutdown_when_done: true
    lockstep_republish_s: 1.0

learner:
  ros__parameters:
    task: code
    noop: true
    algo: q
    seed: 0
    # The budget: at most this many episodes (in process the runs that balance do so by 250).
    max_episodes: 3000
    shutdown_when_done: true
    runs_root: runs
    q.reading: code
    q.alpha: 0.1
    q.gamma: 0.99
    q.epsilon: 0.1
    q.operator: bellman
    speed_estimates: true
    q.tiles.n_tilings: 32
    # the 5 joint angles, the ball's x, y, vx, vy (the code's widths), the 5 speed estimates
    q.tiles.widths: '0.025,0.025,0.025,0.025,0.025,0.03125,0.03125,0.03125,0.03125,0.0125,0.0125,0.0125,0.0125,0.0125'
    # 2^22 rows of 11 float32 weights: 185 MB (a checkpoint is as large).
    q.tiles.memory_size: 4194304
    q.tiles.weight_dtype: float32
    # A checkpoint of 185 MB after every 1-s episode would cost more than the episode.
    checkpoint_every: 250
    keep_checkpoints: '4'
    eval.every: 250
    eval.limit_s: 60.0
    eval.stop_when_balanced: true
    eval.give_up_after: 2

recorder:
  ros__parameters:
    bags_root: bags
    use_sim_time: true
    grace_s: 2.0
