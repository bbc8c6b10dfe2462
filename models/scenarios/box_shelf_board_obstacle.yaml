# The default scene with an obstacle on the carry path: the rack's lower board
# made deeper, its front edge 2.5 cm nearer the robot than the other's (a
# strip 3 cm deep in front of it), into the path of the box's front face.
# Carried to a top slot as adapted (the frame-aware leader rises from the lift
# straight to in front of the slot), the held box's front corner and the
# leading palm's edge strike the strip as they pass the lower board; the
# keyframes themselves pass clear of it.  The clearance repair (`clearance`)
# backs the path away from the rack while it passes.
# `goals` is the schedule a run of this scene uses when none is given.
X_WRobot: {xyz: [0.0, 0.0, 0.0]}
initial_arm_q:                  # palms 0.06 m beside the box at the pick pose
  left: [2.047, -0.892, 1.262, -2.371, -0.891, -0.94]
  right: [1.569, -1.792, -0.892, -2.027, 0.785, -1.573]
directives:                     # Drake's model directives: the fixed models, welded to the world
  - add_model: {name: table, file: "package://drake_lfd_models/scene/table.sdf"}
  - add_weld: {parent: world, child: "table::table", X_PC: {translation: [0.53, -0.31, 0.0]}}
  - add_model: {name: shelf, file: "package://drake_lfd_models/scene/shelf.sdf"}
  - add_weld: {parent: world, child: "shelf::shelf", X_PC: {translation: [0.38, 0.13, 0.0]}}
  - add_model: {name: board, file: "package://drake_lfd_models/scene/obstacle_board.sdf"}
  - add_weld: {parent: world, child: "board::obstacle_board", X_PC: {translation: [0.37, 0.13, 0.97]}}
box:
  size: [0.16, 0.20, 0.16]     # [depth x, width y (squeezed), height z]
  mass: 1.0
  friction: 0.8
  hydroelastic_modulus: 1.0e+6
  dissipation: 10.0
  point_stiffness: 1.0e+5
  resolution_hint: 0.02
  color: [0.75, 0.55, 0.30, 1.0]
pick:                           # resting on the table top (z = 0.70)
  name: pick
  X_WO: {xyz: [0.40, -0.13, 0.78]}
slots:                          # resting on the boards (tops 0.98 and 1.20)
  - {name: low_front, X_WO: {xyz: [0.465, 0.13, 1.06]}}
  - {name: low_back, X_WO: {xyz: [0.505, 0.13, 1.06]}}
  - {name: high_front, X_WO: {xyz: [0.465, 0.13, 1.28]}}
  - {name: high_back, X_WO: {xyz: [0.50, 0.13, 1.28]}}
transport:                      # the carry path of the recorded demo
  lift: 0.03                    # first lift off the table, m
  carry_x: 0.29                 # box x while carried in front of the rack
  carry_above_slot: 0.015       # height above the slot when sliding in, m
grasp:
  press_depth: 0.001            # palm targets 1 mm inside the faces; the squeeze is the force below
  palm_roll_deg: 0.0
  approach_clearance: 0.06
  squeeze_force: 12.0            # physical runs: N per palm (about 2x what friction 0.8 needs)
  payload_compensation: true    # physical runs: the arms' feed-forward carries the box's weight while lifted
  carry_speed_limit: 0.25       # physical runs: palm speed while held, m/s (faster carries slip more)
simulation:
  time_step: 0.004
  contact_model: hydroelastic_with_fallback
  discrete_contact_approximation: sap
  penetration_allowance: 0.001
goals: "high_front@0,high_back@4.5"
clearance:
  margin: 0.008                # m: the run keeps this from the boards and the table
