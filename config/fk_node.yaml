# fk_node parameters (ros2 run hexapod_control fk_node --ros-args --params-file <this file>).
# Units SI; write doubles with a dot.  Omitted: machine_file and
# initial_guess (default: the machine's home pose).
/**:
  ros__parameters:
    world_frame: world
    tolerance: 1.0e-9              # m, largest |l(q) - l_measured| of a solution
    max_iterations: 20             # Newton-Raphson iterations per feedback message
    max_step: 0.05                 # m or rad, divergence guard (distance from the guess)
    diagnostics_period: 0.5        # s
    log_throttle: 2.0              # s
    realtime_priority: 0           # SCHED_FIFO priority (1-99), 0: normal scheduling
    cpu_affinity: ''               # CPU list ("1", "0-1"), '': any CPU
