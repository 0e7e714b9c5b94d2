"""hexapod_control: kinematics, dynamics and ROS 2 nodes for a hexapod (Stewart) platform."""
