# plant_node parameters (ros2 run hexapod_control plant_node --ros-args --params-file <this file>).
# Units SI; write doubles with a dot.  Omitted: machine_file and
# initial_pose (default: the machine's home pose).
# Lockstep: add -p mode:=lockstep here and -p use_sim_time:=true to the other nodes.
/**:
  ros__parameters:
    mode: realtime                 # realtime | lockstep
    world_frame: world
    control_period: 0.001          # s per control cycle
    timer_phase: 0.0               # fraction of a period where the realtime timer ticks
    integration_step: 0.001        # s, plant step (control_period must be a multiple)
    friction: false                # simulate joint friction (a much costlier step); feedforward_node's
                                   # enable_friction must agree: both with friction:=true (launch, bringup)
    effort: actuator               # actuator (82) | motor (K_t i / K_a)
    integrator: frozen             # frozen (fast, coefficients per 4 ms window) | rk4 (reference)
    encoder_resolution: 1.0e-8     # m
    encoder_noise: 0.0             # m (std)
    velocity_noise: 0.0            # m/s (std)
    noise_seed: 0
    command_timeout: 0.1           # s, realtime: stop after this without a command
    on_command_timeout: brake      # brake (drive watchdog, latched) | coast (zero voltage)
    hold_until_commanded: true     # realtime: braked (still) until the first commands
    brake_release_delay: 0.5       # s, realtime: brakes release after this long of steady commands
    republish_period: 0.25         # s, lockstep: re-publish feedback and /clock while waiting
    marker_period: 0.1             # s, MarkerArray period (0: off)
    diagnostics_period: 0.5        # s
    log_throttle: 2.0              # s
    realtime_priority: 0           # SCHED_FIFO priority (1-99), 0: normal scheduling
    cpu_affinity: ''               # CPU list ("1", "0-1"), '': any CPU
