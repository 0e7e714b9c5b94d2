# ik_node parameters (ros2 run hexapod_control ik_node --ros-args --params-file <this file>).
# Units SI; write doubles with a dot.  Omitted: machine_file (default: the
# installed config/hexapod.yaml) and start_pose (default: its home pose; used
# by start_from start_pose, and auto with use_sim_time).
/**:
  ros__parameters:
    world_frame: world
    control_period: 0.001          # s, servo period (timer without sim time; sampling grid)
    timer_phase: 0.2               # fraction of a period: servo ticks 0.2 of a period after the plant's
    start_from: auto               # estimate: wait for pose_estimate, start there; start_pose; auto: estimate
                                   # in real time, start_pose with use_sim_time (the lockstep simulation)
    start_timeout: 10.0            # s, waiting longer for an acceptable estimate is an ERROR (the wait goes on)
    start_max_age: 0.5             # s, an estimate older than this is not the machine's pose now
    linear_speed: 0.2              # m/s, 12 m/min as in the paper (§9.1)
    linear_acceleration: 1.0       # m/s^2, our choice (≈ 0.1 g, 0.2 s ramps)
    angular_speed: 0.5             # rad/s
    angular_acceleration: 2.0      # rad/s^2
    max_target_distance: 0.5       # m, step bound of a target from the start of its move
    max_target_rotation: 1.0       # rad, same for the rotation
    path_samples: 200              # poses of the planned path checked (one batched call)
    sample_block: 256              # setpoints per vectorised trajectory call
    quaternion_tolerance: 0.001    # largest | |q| - 1 | of a target quaternion
    pose_decimation: 10            # setpoint/pose every N-th tick (viewers, fk re-seed)
    status_period: 0.2             # s, motion_status refresh while moving
    diagnostics_period: 0.5        # s
    log_throttle: 2.0              # s
    realtime_priority: 0           # SCHED_FIFO priority (1-99), 0: normal scheduling
    cpu_affinity: ''               # CPU list ("1", "0-1"), '': any CPU
    # part programs (the next program planned uses the values in force)
    setup_file: ''                 # work offsets and tool table; '': the installed config/setup.yaml
    feed_max: 0.25                 # m/s, tool tip, also of rapids (G0)
    path_acceleration: 1.0         # m/s^2, |tool-tip acceleration|, normal part included
    path_jerk: 20.0                # m/s^3
    path_angular_speed: 0.5        # rad/s
    path_angular_acceleration: 2.0 # rad/s^2
    path_angular_jerk: 40.0        # rad/s^3
    blend_tolerance: 0.0001        # m, G64 without P
    jerk_limited: true             # false: trapezoidal feed profiles (the paper's study)
    drive_margin: 0.9              # share of the motor current / voltage limits a program may use
    drive_friction: false          # drive check with joint friction (as feedforward_node compensates)
