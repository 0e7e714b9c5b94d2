"""The controller alone: ik_node, fk_node and feedforward_node with their
params files — the graph of sim.launch.py without plant_node, for a machine
whose drives (or a plant started elsewhere) take motor_voltages and publish
strut_feedback.

    ros2 launch hexapod_control controller.launch.py friction:=true

Arguments as sim.launch.py's (``--show-args``).  ``friction`` says whether the
machine has the machine file's joint friction: set it to what the machine
(or the plant_node it runs against) has.  mode:=lockstep runs the nodes on
the /clock of a lockstep plant.  In either mode ik_node starts where the
machine stands (``start_from: estimate``): no setpoint until fk_node's
pose_estimate of the machine is accepted.
"""
from hexapod_control.tools.graph import launch_description


def generate_launch_description():
    return launch_description(plant=False)
