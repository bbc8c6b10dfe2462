# Plant settings of the physical pick-and-place, applied over the scene's own
# `simulation` block (Drake's MultibodyPlantConfig fields; see
# drake_lfd/systems/scenario.py).  docs/physical_station.md has the runs
# these were chosen from.
#
# Contact: the box is compliant-hydroelastic, so it rests on the table and the
# shelf boards on pressure patches; each palm's 3 x 3 grid of 1 cm pads is
# point contact, nine SAP constraints per palm instead of nine meshed patches
# (far cheaper, and it keeps the box from spinning about the palm-to-palm
# line).  The squeeze is a force (the scenario's grasp.squeeze_force) and the
# palm targets lie only grasp.press_depth inside the faces: with stiff point
# contact a deep press would squeeze hard enough to bend the wrists.
# Everything point contact (the box too) is not stable at this step.
time_step: 0.016666667          # s: two plant steps per 30 Hz tick
contact_model: hydroelastic_with_fallback
discrete_contact_approximation: sap
penetration_allowance: 0.001    # m
