# Plant settings of the physical pick-and-place (diagrams/pick_and_place.py
# --physical), applied over the scene's own `simulation` block (a
# SimulationSpec: see drake_lfd/systems/scenario.py).
#
# Contact: hydroelastic_with_fallback.  The box is compliant-hydroelastic, so
# it rests on the table and the shelf boards on pressure patches; each palm's
# 3 x 3 grid of 1 cm pads is point contact (models/adam: PALM_HYDROELASTIC),
# nine SAP constraints per palm instead of nine meshed patches of tens of
# polygons each: the run is about 3.3x faster (real-time factor 3.8 -> 12.7 on
# the same loaded machine), and with the 1 mm press the default run's slip and
# closed chain stay close (6.0 vs 6.2 mm, 3.0 vs 2.3 mm).  The squeeze
# is a force (the scenario's grasp.squeeze_force, a joint-torque feed-forward)
# and the palm targets lie only grasp.press_depth = 1 mm inside the faces:
# with stiff point contact a deep press would squeeze ~40 N and bend the
# wrists (closed chain 6.9 mm / 1.8 deg at 4 mm).
# Time step 1/60 s (two plant steps per 30 Hz tick).  With the rigid-
# hydroelastic pads tried first, slip grew with the step (wide box: 4.2 mm at
# 4 ms, 6.1 mm at 1/120 s, 11.6 mm at 1/60 s); the carry speed limit
# (grasp.carry_speed_limit) keeps it under 10 mm at 1/60 s.  Everything
# point contact (the box too) is not stable at 1/60 s: the box is thrown.
time_step: 0.016666667
contact_model: hydroelastic_with_fallback
discrete_contact_approximation: sap
penetration_allowance: 0.001
