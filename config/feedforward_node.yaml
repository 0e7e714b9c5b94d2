# feedforward_node parameters (ros2 run hexapod_control feedforward_node --ros-args --params-file <this file>).
# Units SI; write doubles with a dot.  Omitted: machine_file, and the gains
# kp, kd, ki, whose defaults are derived from the machine file and
# control_period (drive model, 25 Hz closed-loop bandwidth at 1 ms and
# 25 Hz * 1 ms / control_period beyond, damping ratio 0.8, integral corner at
# 1/8 of it; see docs/design/gains.md).  For the shipped machine at 1 ms:
#   kp: 1.724e7    # N/m
#   kd: 3.349e4    # N*s/m (plus ≈ 1.42e5 N*s/m of back-emf damping)
#   ki: 3.385e8    # N/(m*s)
/**:
  ros__parameters:
    world_frame: world
    sync: auto                     # stamp (lockstep) | latest (real time) | auto (by use_sim_time)
    control_period: 0.001          # s
    enable_rigid_inertial: true
    enable_actuator_inertial: true
    enable_coriolis: true
    enable_damping: true
    enable_gravity: true
    enable_friction: false         # compensate the joint friction (machine file friction.coefficient > 0):
                                   # as plant_node's friction (the machine's); both: friction:=true (launch, bringup)
    integral_limit: 2000.0         # N, anti-windup bound of |ki * integral|
    inductance_compensation: true  # add L di/dt
    feedback_timeout: 0.5          # s, watchdog -> zero voltage
    following_error_limit: 0.005   # m, |l_set - l| of any strut -> latched hold (0: off)
    max_setpoint_step: 0.005       # m per control period of stamp difference (<= 10 periods)
    max_setpoint_rotation: 0.02    # rad per control period of stamp difference
    terms_decimation: 10           # per-term topics every N-th cycle (for plots; 1: every cycle)
    diagnostics_period: 0.5        # s
    log_throttle: 2.0              # s
    realtime_priority: 0           # SCHED_FIFO priority (1-99), 0: normal scheduling
    cpu_affinity: ''               # CPU list ("1", "0-1"), '': any CPU
