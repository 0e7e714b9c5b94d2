# Topic contract of hexapod_control: the one place where topic and service
# names, message and service types, units, frames and QoS are written.  Nodes
# and tools read this file (hexapod_control.contract); no topic or service
# name is spelled in code.
#
# Names are relative (snake_case) so that namespaces (-r __ns:=/cell1) and
# remaps (-r pose_target:=/my/target) work; /diagnostics and /clock are
# absolute by ROS convention.  Only standard message types (common_interfaces):
# any ROS 2 install can echo them.
#
# Frames: `world` is W (fixed to the base, Y up, gravity along -Y);
# `platform` is P (fixed to the moving platform at its reference point).
# Orientation quaternions are ROS order (x, y, z, w) and represent W_R_P
# = Rz(phi) Rx(theta) Rz(psi) (z-x-z Euler angles).  SI units throughout.
# Every output carries the header.stamp of the input it was computed from.

frames:
  world: world
  platform: platform

joint_names:
  # strut i joins base joint b_i to platform joint a_i (Tables I and II)
  struts: [strut_1, strut_2, strut_3, strut_4, strut_5, strut_6]
  # generalized coordinates q of docs/equations.md (position of p_o in W, z-x-z angles)
  pose: [x, y, z, phi, theta, psi]

qos_profiles:
  # servo-rate streams: reliable, so that the lockstep loop loses nothing.
  # depth = the writer's history: a reliable keep_last writer drops a sample a
  # reader has not acknowledged once `depth` newer ones exist (a recorder
  # starved of CPU for tens of ms lost messages at 10; 1000 rides out a second
  # at 1 kHz, a few MB per process).  reader_depth = the nodes' own
  # subscriptions in real time: a node that fell behind works through at most
  # this many old samples (a deep backlog is latency); on sim time (lockstep)
  # they use `depth`, since every sample counts there and fk_node, outside the
  # loop's critical path, may lag and catch up.  reader_reliability = the nodes'
  # real-time subscriptions: best effort (a servo sample is superseded by the
  # next one a period later; the writer then keeps no acknowledgement state for
  # that reader); lockstep stays reliable.
  stream: {reliability: reliable, durability: volatile, history: keep_last, depth: 1000, reader_depth: 10,
           reader_reliability: best_effort}
  # commands and targets from people or tools
  command: {reliability: reliable, durability: volatile, history: keep_last, depth: 10}
  # latest state that a late joiner must still see
  latched: {reliability: reliable, durability: transient_local, history: keep_last, depth: 1}
  # a stream of state changes: none lost to a live subscriber, the last ones kept for late joiners
  events: {reliability: reliable, durability: transient_local, history: keep_last, depth: 10}
  diagnostics: {reliability: reliable, durability: volatile, history: keep_last, depth: 20}
  # /clock: best effort as rclpy's own time source reads it; depth 10 so that
  # a stray /clock arriving just after the plant's does not displace it in
  # ik_node's reader (its servo ticks): the refused one is dropped, the tick kept
  clock: {reliability: best_effort, durability: volatile, history: keep_last, depth: 10}

topics:
  pose_target:
    name: pose_target
    type: geometry_msgs/msg/PoseStamped
    qos: command
    frame: world
    units: 'position m; orientation unit quaternion (x, y, z, w) of W_R_P'
    description: 'Pose target of the platform; ik_node plans a trapezoidal move to it.'
    publishers: [target, user]
    subscribers: [ik_node]

  motion_status:
    name: motion_status
    type: diagnostic_msgs/msg/DiagnosticStatus
    qos: events
    units: 'level OK/WARN; values: state (idle|moving|queued: targets; running|holding|held: programs; done|rejected|aborted), reason (code, empty unless rejected), kind (target|program), target_stamp (s, the header.stamp of the target; 0 for programs), target_seq (count of targets and programs received), program (12 hex digits of the SHA-256 of the program text), line and col (program position: the current line while running, the offending one when rejected), fraction (0-1 of the path done), remaining (s), feed (commanded tool-tip speed, m/s), override (feed override in force)'
    description: 'One message per event of ik_node (target accepted, queued behind the running move, program running / holding / held / at a new line, done, aborted, or rejected with a reason code and, for a program, line:col), refreshed while moving; the last 10 are kept for late joiners.'
    publishers: [ik_node]
    subscribers: [target, run_program, monitor, demo]

  program:
    name: program
    type: std_msgs/msg/String
    qos: command
    units: 'RS274/NGC part program text (the G-code subset of docs/gcode.md): tool-tip coordinates in the active work frame, mm (G21) or inch (G20), A B C in degrees'
    description: 'A part program for ik_node: parsed, planned and checked whole before any motion, then run, or rejected naming line:col and the reason on motion_status.  Refused while any motion is under way.'
    publishers: [run_program, demo, user]
    subscribers: [ik_node]

  feed_override:
    name: feed_override
    type: std_msgs/msg/Float64
    qos: latched
    units: 'factor 0.0-2.0 of the programmed feed (1.0: as programmed); values outside are refused'
    description: 'Feed override of the running program, applied online within the motion limits (jerk-limited change of speed); the last value is kept for late joiners.'
    publishers: [user, run_program]
    subscribers: [ik_node]

  setpoint_cartesian:
    name: setpoint/cartesian
    type: trajectory_msgs/msg/JointTrajectory
    qos: stream
    frame: world
    joints: pose
    units: 'one point; positions q [m, rad], velocities qd [m/s, rad/s], accelerations qdd [m/s^2, rad/s^2] (z-x-z Euler angle rates); header.stamp = the time the point is for'
    description: 'Cartesian setpoint (q, qd, qdd) sampled at the servo rate.'
    publishers: [ik_node]
    subscribers: [feedforward_node, demo]

  setpoint_pose:
    name: setpoint/pose
    type: geometry_msgs/msg/PoseStamped
    qos: stream
    frame: world
    units: 'position m; orientation quaternion (x, y, z, w)'
    description: 'The Cartesian setpoint as a pose, every pose_decimation-th servo tick (ik_node parameter), for viewers and for fk_node to re-seed from after a failure.'
    publishers: [ik_node]
    subscribers: [fk_node, monitor]

  setpoint_struts:
    name: setpoint/struts
    type: trajectory_msgs/msg/JointTrajectory
    qos: stream
    joints: struts
    units: 'one point; positions l [m], velocities [m/s], accelerations [m/s^2]'
    description: 'Strut setpoints from inverse kinematics (6)-(23), for viewers and recorders (feedforward_node takes the Cartesian setpoint and computes them itself).'
    publishers: [ik_node]
    subscribers: [monitor]

  strut_feedback:
    name: strut_feedback
    type: sensor_msgs/msg/JointState
    qos: stream
    joints: struts
    units: 'position l [m], velocity [m/s], effort = actuator force on the nut [N]'
    description: 'Measured strut lengths (encoders).'
    publishers: [plant_node]
    subscribers: [fk_node, feedforward_node, monitor]

  pose_estimate:
    name: pose_estimate
    type: geometry_msgs/msg/PoseStamped
    qos: stream
    frame: world
    units: 'position m; orientation quaternion (x, y, z, w)'
    description: 'Platform pose from forward kinematics of the strut feedback; only converged solutions are published.'
    publishers: [fk_node]
    subscribers: [monitor, demo]

  twist_estimate:
    name: twist_estimate
    type: geometry_msgs/msg/TwistStamped
    qos: stream
    frame: world
    units: 'linear: velocity of p_o in W [m/s]; angular: omega in W [rad/s]'
    description: 'Platform twist J1 * l_dot from the strut-rate feedback.'
    publishers: [fk_node]
    subscribers: [monitor]

  joint_forces:
    name: feedforward/joint_forces
    type: sensor_msgs/msg/JointState
    qos: stream
    joints: struts
    units: 'effort = actuator (ballscrew-on-nut) force f_i [N], (70); position/velocity = strut setpoint l [m], l_dot [m/s]'
    description: 'Computed-torque feedforward: inverse dynamics at the setpoint, enabled terms only.'
    publishers: [feedforward_node]
    subscribers: [monitor, user]

  feedforward_terms:
    # one topic per term: feedforward/terms/rigid_inertial, .../gravity, ...
    name: feedforward/terms/{term}
    type: sensor_msgs/msg/JointState
    qos: stream
    joints: struts
    terms: [rigid_inertial, actuator_inertial, coriolis, damping, gravity, friction]
    units: 'effort = the term as a motor-side force [N] (motor torque / K_a); all six terms sum to the motor torque / K_a'
    description: 'Per-term breakdown of the feedforward (the paper Fig. 8), for people, plots and recorders: published every terms_decimation-th cycle (feedforward_node parameter, shipped 10; 1 for every cycle); disabled terms publish 0.'
    publishers: [feedforward_node]
    subscribers: [monitor, record]

  motor_voltages:
    name: motor_voltages
    type: std_msgs/msg/Float64MultiArray
    qos: stream
    units: 'six motor voltages [V], strut order, clamped to the machine voltage limit (the shape of ros2_control forward command controllers); layout one dimension labelled strut of size 6, data_offset 0; no header: nothing else is encoded (latency is measured by arrival time); in lockstep each message advances the plant by one control period'
    description: 'Motor voltage command: feedforward + joint-space PD(+I) through the DC-motor model (94)-(96).'
    publishers: [feedforward_node]
    subscribers: [plant_node, monitor]

  drive_enable:
    name: drive_enable
    type: std_msgs/msg/Bool
    qos: latched
    units: 'true: drives enabled, holding brakes released; false: drives disabled, brakes engaged'
    description: 'Drive enable from feedforward_node: false while it has stopped the drives (following-error stop, no strut_feedback within feedback_timeout), when a machine must hold on its brakes instead of falling at zero voltage; true otherwise.  Published on every change, the last one kept for late joiners; reset_fault without a fault sends true again.  Only feedforward_node may publish it; plant_node releases its brakes only after a true that came after the stop and on steady commands that take the platform weight (docs/safety.md).'
    publishers: [feedforward_node]
    subscribers: [plant_node, monitor]

  true_pose:
    name: plant/true_pose
    type: geometry_msgs/msg/PoseStamped
    qos: stream
    frame: world
    units: 'position m; orientation quaternion (x, y, z, w)'
    description: 'The simulated machine true pose, for evaluation only.'
    publishers: [plant_node]
    subscribers: [demo, monitor]

  markers:
    name: visualization
    type: visualization_msgs/msg/MarkerArray
    qos: stream
    frame: world
    units: 'm'
    description: 'Struts and platform for RViz / Foxglove (published at a reduced rate).'
    publishers: [plant_node]
    subscribers: [user]

  diagnostics:
    name: /diagnostics
    type: diagnostic_msgs/msg/DiagnosticArray
    qos: diagnostics
    units: 'level OK/WARN/ERROR/STALE; values as key/value strings with units in the key'
    description: 'Health of every node: iterations, residuals, watchdogs, rejected inputs.'
    publishers: [ik_node, fk_node, feedforward_node, plant_node]
    subscribers: [monitor]

  clock:
    name: /clock
    type: rosgraph_msgs/msg/Clock
    qos: clock
    units: 's (simulated time)'
    description: 'Simulated time, published by plant_node in lockstep mode (nodes run with use_sim_time).'
    publishers: [plant_node]
    subscribers: [ik_node, fk_node, feedforward_node]

services:
  # Relative like the topics (namespaces and -r remaps apply), under the
  # feedforward/ prefix of the node's other endpoints rather than ~/ (private
  # to the node's name): a tool finds it from the contract and the namespace
  # without knowing what the node was named (-r __node:=...), as it finds
  # feedforward/joint_forces.  One feedforward_node per namespace, as its
  # topics already require.
  reset_fault:
    name: feedforward/reset_fault
    type: std_srvs/srv/Trigger
    units: 'response: success (true: the fault is cleared and the node follows setpoints again; also true when there is no fault), message (the reason of a refusal and what to do)'
    description: 'Clears a latched following-error trip of feedforward_node (FOLLOWING_ERROR_HOLD or FOLLOWING_ERROR_STOP).  Refused while the setpoint strut lengths are farther than following_error_limit from the measured ones (resuming would jump): bring the setpoint back to the machine first (a pose_target at pose_estimate).'
    servers: [feedforward_node]
    clients: [user]

  program_hold:
    name: program/hold
    type: std_srvs/srv/Trigger
    units: 'response: success (false: no program loaded), message'
    description: 'Feed hold: a jerk-limited stop of the running program on its path; program/resume continues from there.'
    servers: [ik_node]
    clients: [run_program, user]

  program_resume:
    name: program/resume
    type: std_srvs/srv/Trigger
    units: 'response: success (false: no program loaded), message'
    description: 'Continues a held program (feed hold, M0/M1 pause) from where it stopped.'
    servers: [ik_node]
    clients: [run_program, user]

  program_abort:
    name: program/abort
    type: std_srvs/srv/Trigger
    units: 'response: success (false: no program loaded), message'
    description: 'Stops the program on its path (jerk-limited) and drops it; ik_node then holds there, idle.'
    servers: [ik_node]
    clients: [run_program, user]
