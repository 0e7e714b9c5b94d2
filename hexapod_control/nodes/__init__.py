"""ROS 2 nodes of hexapod_control (console scripts under lib/hexapod_control/).

``ik_node``          pose target -> trapezoidal move -> Cartesian and strut setpoints
``fk_node``          strut feedback -> Newton-Raphson pose estimate and twist
``feedforward_node`` setpoint + feedback -> computed torque + PD(+I) -> motor voltages
``plant_node``       motor voltages -> simulated machine (real time or lockstep)

Each node is a thin adapter: parse (hexapod_control.conversions) -> one core
call -> publish.  Topic names, types and QoS come from the topic contract
(hexapod_control.contract); parameters are declared once, with description,
unit and range, in each node's ``PARAMS`` (see params.ParamSpec); the shared
plumbing is split by concern — ``params``, ``reporting`` (diagnostics, log),
``inputs``, ``base`` (HexapodNode), ``runner`` (the executor loop) — and
``common`` re-exports it in one import.  See the README and docs/parameters.md.
"""
