# Machine cell setup of hexapod_control: work offsets and tool table for part
# programs (hexapod_control.toolpath; ik_node parameter setup_file).
#
# Frames (see the README's Conventions): M is the G-code machine frame, Z up:
# X_M = X_W, Y_M = -Z_W, Z_M = Y_W (W_R_M = Rx(-90 deg)).  Units: m and degrees.
# A B C rotate about the fixed X, Y, Z axes in that order: R = Rz(C) Ry(B) Rx(A).

# Origin of M in W [m]: the platform reference point p_o at the home pose, so
# that with no tool (G49) the machine's home is X0 Y0 Z0 A0 B0 C0 in M.
machine_origin: [0.0, 0.3, 0.0]

# Tool tip with no tool selected (G49), a point in P [m]: p_o itself.
no_tool: [0.0, 0.0, 0.0]

# Work offsets G54 ... G59: pose of the part's frame in M.  position [m];
# rotation_deg [A, B, C] [deg].  G10 L2 P<n> sets them in a program.
work_offsets:
  G54:
    # the paper's circle (§9.1): its plane is the horizontal plane tilted 30 deg about X
    position: [0.0, 0.0, 0.0]
    rotation_deg: [30.0, 0.0, 0.0]
  G55:
    # a part on the table: its top face 0.5 m below the home point, unrotated
    # (the 100 mm end mill, tool 2, is then 50 mm above it at home)
    position: [0.0, 0.0, -0.5]
    rotation_deg: [0.0, 0.0, 0.0]

# Tool table (G43 H<n>): tool tip in P [m].  P's z axis points up, away from
# the spindle: a tool hangs at negative z.  The spindle nose is 0.35 m below p_o.
tools:
  1:
    description: 'spindle nose gauge point'
    tip: [0.0, 0.0, -0.35]
  2:
    description: '100 mm end mill'
    tip: [0.0, 0.0, -0.45]
