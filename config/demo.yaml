# Settings of the main-job demo (python -m hexapod_control.tools.demo, `make demo`).
# Units: m, s, deg (angles are degrees here for people; the code converts).
# Command-line options override these values (see --help).

circle:
  # The paper's §9.1 study: radius 0.40 m at 12 m/min, constant horizontal
  # platform; the demo writes it as a part program (demo.circle_program; the
  # full circle is config/programs/paper_circle.ngc).  Tilt, acceleration and
  # centre are not given by the paper: the values are trajectory.py's (centre
  # at the home position, where the whole circle is reachable; 30° tilt about
  # X; 1 m/s², ik_node's path_acceleration for the demo).
  radius: 0.40                  # m (paper)
  feed: 0.2                     # m/s = 12 m/min (paper)
  accel: 1.0                    # m/s², largest path acceleration (our choice)
  tilt_deg: 30.0                # deg about X from the horizontal X-Z plane (our choice)
  center: [0.0, 0.3, 0.0]       # m in W (the home position)
  orientation_deg: [0.0, -90.0, 0.0]   # z-x-z φ θ ψ: horizontal platform (home)
  start_angle_deg: 0.0          # where on the circle it starts (0: centre + r·X)
  turns: 1.0                    # the main job runs the full circle

# Time the machine holds still after each phase before the next starts [s];
# the contour error is evaluated on the circle itself (its profile's duration).
dwell: 0.1

# The runs, each the whole program: computed-torque feedforward with the
# jerk-limited feed profile; feedback only (every enable_<term> parameter of
# feedforward_node set false); the feedforward with the trapezoidal profile of
# the paper's study (ik_node jerk_limited false), comparable with its Fig. 8.
runs: [feedforward, feedback_only, trapezoidal]

# The part: after the circle's runs the full demo runs this program once, with
# the feedforward (the run 'part', part_feed.png); --quick leaves it out unless
# --part asks for it, --no-part leaves it out.  A file, or a path in the
# package's config/.  A pocket wall: sharp (G61) and blended (G64 P0.05)
# corners, 4 mm arcs, an A/B tilt of the 100 mm end mill (tool 2, work offset G55).
part_program: programs/part_pocket.ngc

# Node parameters the demo passes on top of config/<node>.yaml.
nodes:
  plant_node: {marker_period: 0.05}
  ik_node: {}
  fk_node: {}
  feedforward_node: {}

# Joint friction (machine file: friction.coefficient).  false: the plant
# simulates none (it costs ~10x per step) and the feedforward leaves its
# friction term out (the model must match the machine); true (= compensated,
# --friction): the plant simulates it and the feedforward compensates it;
# uncompensated (--friction uncompensated): the plant simulates it and the
# controller does not know it, a mismatch on purpose.  Fig. 10 is computed
# along the commanded circle by dynamics.inverse_dynamics with and without
# friction either way.
friction: false

# Wall-clock limits [s] (a stuck graph fails instead of hanging).
timeouts:
  startup: 60.0                 # all nodes discovered
  phase: 900.0                  # one phase (approach, circle, home)
