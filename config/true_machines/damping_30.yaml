# A "true machine" for the demo's --true-machine: config/hexapod.yaml with 30 %
# more viscous damping in the drives than the controller's model (bearings,
# nut, seals run stiffer: the damping term V_a of the strut, (82), scales with
# both).  The plant runs this file, the controller config/hexapod.yaml; nothing
# else differs (test/core/test_true_machines.py).
#   drive.screw_damping  1.0e-3 -> 1.3e-3 N·m·s/rad
#   drive.motor_damping  5.0e-4 -> 6.5e-4 N·m·s/rad
#   name
# make demo ARGS="--quick --true-machine config/true_machines/damping_30.yaml"
#
# The machine of Harib & Srinivasan, "Kinematic and dynamic analysis of Stewart
# platform-based machine tool structures", Robotica 21 (2003).
#
# Units: SI (m, kg, s, N, N·m, V, A, rad).  Frames: W fixed to the base, Y up
# (gravity along −Y); P fixed to the platform at its reference point pₒ.
# Pose q = [X, Y, Z, φ, θ, ψ]: pₒ in W and z-x-z Euler angles (W_R_P = Rz Rx Rz).
#
# Geometry is the paper's (Tables I and II).  The paper gives no mass,
# inertia, drive or motor data: every such value below is this project's own
# estimate for a machine of this size (struts ≈ 3.3 m, platform joint circle
# ≈ 0.45 m across), with the reasoning beside it.
name: harib_srinivasan_2003_damping_30

gravity: [0.0, -9.81, 0.0]          # W, m/s²: standard g along −Y (paper §2)

# Symmetric home pose: platform horizontal (its z axis along +Y, θ = −π/2),
# 0.3 m above the W origin; strut lengths alternate 3.2897 / 3.4264 m.
home_pose: [0.0, 0.3, 0.0, 0.0, -1.5707963267948966, 0.0]

poses:
  # The paper's example pose (30); its strut lengths are (31).
  paper_example: [0.2, 0.3, -0.4, 0.1, -1.4, 0.1]
  # The paper's initial guess for the forward-kinematics example (Table III, k = 0).
  paper_fk_guess: [0.25, 0.25, -0.45, 0.07, -1.7, 0.07]

platform_points:                    # ᴾaᵢ in P, m (Table I)
  - [0.225, 0.0, -0.228]
  - [0.1125, 0.1949, -0.228]
  - [-0.1125, 0.1949, -0.228]
  - [-0.225, 0.0, -0.228]
  - [-0.1125, -0.1949, -0.228]
  - [0.1125, -0.1949, -0.228]

base_points:                        # bᵢ in W, m (Table II)
  - [1.7580, 2.8, -1.015]
  - [1.6021, 3.07, -0.925]
  - [-1.7580, 2.8, -1.015]
  - [-1.6021, 3.07, -0.925]
  - [0.0, 2.8, 2.03]
  - [0.0, 3.07, 1.85]

joints:
  # The paper's main case (a): universal joints at the base, spherical at the platform.
  base: universal
  platform: spherical
  # uᵢ in W (the universal joint is at the base): the fixed pin of each base
  # joint, horizontal and perpendicular to the strut at home (uᵢ = Y × nᵢ,
  # normalised), so |cᵢ·nᵢ| = 1 at home: the joint is as far as it can be
  # from its singularity (cᵢ ⟂ nᵢ).  Our choice; the paper gives no axes.
  universal_axes:
    - [0.552062, 0.0, 0.833803]
    - [0.440111, 0.0, 0.897944]
    - [0.446060, 0.0, -0.895003]
    - [0.557590, 0.0, -0.830116]
    - [-0.998126, 0.0, 0.061190]
    - [-0.997698, 0.0, -0.067815]

platform:
  # Estimate: a welded steel platform ≈ 0.6 m across plus a 5-10 kW spindle
  # and its housing; 150 kg total.
  mass: 150.0
  # Estimate: the spindle hangs below the joint plane (z = −0.228 m in P), so
  # the centre of mass sits 0.30 m below pₒ along the platform's z axis.
  center_of_mass: [0.0, 0.0, -0.30]
  # Estimate, about the COM in P: a disc of radius 0.30 m and height 0.40 m,
  # Ixx = Iyy = m(3r² + h²)/12 = 5.4, Izz = m r²/2 = 6.75 kg·m².
  inertia:
    - [5.4, 0.0, 0.0]
    - [0.0, 5.4, 0.0]
    - [0.0, 0.0, 6.75]

strut:
  moving_part:
    # Part 1 (moves axially): ballscrew nut, inner tube ≈ 1.6 m of 80 mm
    # steel tube and the platform-side joint housing: 14 kg.
    mass: 14.0
    com_distance: 0.80              # l₁ from the platform joint: mid-tube, m
    inertia_axial: 0.015            # Ī_aa1: m r² with r ≈ 33 mm, kg·m²
    inertia_normal: 3.0             # Ī_nn1: m L²/12 with L = 1.6 m, kg·m²
  fixed_part:
    # Part 2 (only rotates): outer tube ≈ 1.8 m, ballscrew bearing housing
    # and a 1 kW servo motor near the base joint: 30 kg.
    mass: 30.0
    com_distance: 0.70              # l₂ from the base joint (motor end heavy), m
    inertia_axial: 0.05             # Ī_aa2: tube + motor, r ≈ 40 mm, kg·m²
    inertia_normal: 8.1             # Ī_nn2: m L²/12 with L = 1.8 m, kg·m²
  # Stroke: 2.70-4.10 m covers home (3.29/3.43 m), the paper's pose (3.05-
  # 3.69 m) and the 0.40 m circle with margin; a ballscrew of ≈1.4 m travel.
  length_range: [2.70, 4.10]

drive:
  # Ballscrew + belt: a 10 mm-pitch screw driven by the motor through a 2:1
  # reduction (two motor turns per screw turn).  Estimates.
  screw_pitch: 0.010                # p, m/rev
  gear_ratio: 2.0                   # n, motor turns per screw turn
  screw_inertia: 2.5e-4             # J_s: 40 mm × 1.6 m steel screw, kg·m²
  motor_inertia: 1.5e-4             # J_m: 1 kW servo rotor + pulley, kg·m²
  screw_damping: 1.3e-3             # +30 % (true machine); b_s: bearings + nut, N·m·s/rad
  motor_damping: 6.5e-4             # +30 % (true machine); b_m: motor bearings/brushes, N·m·s/rad

motor:
  # Brush DC servo of ≈1 kW (estimates from typical catalogue data).
  torque_constant: 0.30             # K_t, N·m/A
  back_emf_constant: 0.30           # K_b, V·s/rad (= K_t in SI for an ideal motor)
  resistance: 1.0                   # R, Ω
  inductance: 2.0e-3                # L, H (electrical time constant 2 ms)
  voltage_limit: 150.0              # amplifier rail, V
  current_limit: 20.0               # amplifier peak current, A

friction:
  # The paper's friction study uses μ = 0.1 (§10.1).  Set 0 to switch friction off.
  coefficient: 0.1
  ball_radius: 0.025                # spherical joint ball radius, m (estimate)

limits:
  min_sin_theta: 0.1                # |sin θ| margin to the Euler formulation singularity
  max_condition: 1000.0             # largest condition number of J₁⁻¹ accepted for a target
  min_universal_margin: 0.2         # smallest |cᵢ·nᵢ| of a universal joint
  base_joint_angle_max: 0.7         # rad (40°) from the home strut direction, universal joint
  platform_joint_angle_max: 0.7     # rad (40°), spherical joint cone
  # Strut speed for the motion planner: the motor's no-load speed at the 150 V
  # rail is V/K_b = 150/0.30 = 500 rad/s = 79.6 rev/s, i.e. 39.8 screw rev/s
  # through the 2:1 reduction, × 10 mm pitch = 0.40 m/s.  The R·i drop at the
  # 20 A peak (20 V) and the voltage needed for current changes (L di/dt) take
  # ≈ 25 % of it: 0.30 m/s.
  strut_speed: 0.30                 # m/s
  # Strut acceleration: the peak force of one drive is K_t·i_max·n·2π/p =
  # 0.30·20·2·2π/0.010 = 7540 N.  The rotor and screw reflect as a mass of
  # (J_m n² + J_s)(2π/p)² = 8.5e-4·3.95e5 = 335 kg on the strut, plus the
  # moving strut part (14 kg) and a share of the 150 kg platform (≈ 50 kg
  # when two to three struts carry its acceleration): ≈ 400 kg, so the drive
  # alone allows ≈ 19 m/s².  Gravity (≈ 300 N per strut) and friction take
  # little of it; the coupling of the six struts through the platform and
  # the back-EMF at speed take much more: 5 m/s² keeps the current well
  # inside the limit, and the drive check (motion.plan_program's drive_check)
  # enforces the exact current and voltage along each planned program.
  strut_acceleration: 5.0           # m/s²
