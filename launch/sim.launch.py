"""The simulated machine: plant_node, ik_node, fk_node and feedforward_node
with their params files (config/<node>.yaml), real time by default.

    ros2 launch hexapod_control sim.launch.py
    ros2 launch hexapod_control sim.launch.py mode:=lockstep namespace:=/cell1 rate:=500 friction:=true

Arguments (``ros2 launch hexapod_control sim.launch.py --show-args``): mode
(realtime | lockstep), namespace, machine_file, rate [Hz], friction (simulated
by the plant and compensated by the controller, both or neither).  The graph
is hexapod_control.tools.graph's, the same that ``bringup`` starts.  ik_node
starts at the machine's measured pose in real time (``start_from: estimate``:
no setpoint until fk_node's pose_estimate is accepted) and at its
``start_pose`` in lockstep (where the simulated plant starts too).
"""
from hexapod_control.tools.graph import launch_description


def generate_launch_description():
    return launch_description(plant=True)
