# Parameters of the arm_sim node, all at their defaults (the single definition is
# arm_sim.sim_core.SimConfig; a test checks that this file matches it).
# Use: arm_sim --ros-args --params-file config/arm_sim.yaml   (or ros2 run arm_sim arm_sim ...)
# Floating-point values need a decimal point (1.0, not 1): ROS parameters are typed.
arm_sim:
  ros__parameters:
    # 'text': the task of the thesis's text (4 joints, 12-dim state, 8 actions, joint limits,
    # 0.5 m x 0.25 m plate); 'code': the task as the author's code poses it (5 joints, commands
    # of 5 accelerations, the all-zero command is the no-op, no joint limits, 0.25 m square
    # plate; set max_episode_steps: 10000 for its episodes, and keep the text-only values below
    # at their defaults).
    task: text
    # task 'code' only: offer the no-op action (false: 10 actions, all-zero commands refused).
    noop: true
    # 'lockstep': one 0.01 s step per valid command; 'realtime': a 100 Hz timer steps the sim
    # holding the last valid command (zero acceleration until an episode's first command).
    mode: lockstep
    # left (x = -0.125 m), middle, right (x = +0.125 m) or random (middle half of each side).
    ball_start: random
    # Seed of the start-state generator; -1: fresh OS entropy.
    seed: 0
    # 6000 steps = 60 s, the thesis's time limit.
    max_episode_steps: 6000
    # Stop after this many episodes have ended (resets included); 0: never.
    max_episodes: 0
    # At max_episodes: true shuts the node down (exit 0), false leaves it idling.
    shutdown_when_done: false
    # Acceleration of one action, rad/s^2 (thesis: 0.5); commands must use this magnitude.
    accel_rad_s2: 0.5
    # Joint limits in joint order joint_1_s, joint_2_l, joint_3_u, joint_4_r, joint_5_b,
    # joint_6_t. Approximate MH5F values (ROS-Industrial motoman URDF): verify them against
    # your controller.
    position_lower_rad: [-2.9671, -1.1345, -1.0122, -3.3161, -2.1817, -6.2831]
    position_upper_rad: [2.9671, 2.618, 3.2218, 3.3161, 2.1817, 6.2831]
    velocity_limit_rad_s: [2.96, 2.96, 2.96, 3.48, 3.48, 6.97]
    # Plate sides, m (thesis: 0.5 x 0.25).
    plate_size_x_m: 0.5
    plate_size_y_m: 0.25
    # Lockstep: publish the latest state again (same stamp) after this long without a command;
    # 0: never.
    lockstep_republish_s: 1.0
    publish_clock: true
    # Each state also as one /arm/step message, before the others: the learner's control path
    # (state_source 'step').
    publish_step: true
    # The arm, plate and ball as a visualization_msgs/MarkerArray on /arm/markers (RViz,
    # Foxglove; docs/visualization.md): every markers_every_n_steps-th state of an episode and
    # its last state, in the fixed frame markers_frame_id (no /tf is published).
    publish_markers: true
    markers_every_n_steps: 5
    markers_frame_id: world
    # Begin the first episode only once this many subscriptions are matched on each of
    # /joint_states, /ball/odom, /reward and /episode/events (idrrl-bringup: 1, the recorder);
    # 0: at once.
    start_subscribers: 0
    # 'events': rclpy's EventsExecutor (several times less CPU per callback); 'single': the
    # SingleThreadedExecutor that rclpy.spin uses.
    executor: events
