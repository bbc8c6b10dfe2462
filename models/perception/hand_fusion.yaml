# How drake-lfd fuses the person's two tracked hands into one box pose per tick
# (drake_lfd.perception.fusion.BoxPoseFusion; loaded by load_fusion_settings).
# SI units; keys ending in _deg are degrees.
fusion:
  # Gate: two hands whose implied box poses differ by more than this disagree
  # (the one agreeing with the prediction is used, the other dropped); one
  # hand farther than this from the prediction is dropped.
  gate_distance: 0.04
  gate_angle_deg: 15.0
  # Hands that disagree for longer than this stop the estimate (a reported stop).
  disagreement_timeout: 0.3
  # Constant-velocity prediction through gaps of up to this many seconds with
  # no usable hand; after it the estimate is held (invalid) and the safety
  # filter holds, then stops.
  prediction_horizon: 0.2
  # ArUco confidence: a hand's position / rotation deviation at zero
  # reprojection error, growing as (1 + error / reprojection_scale_px).
  aruco_position_sigma: 0.003
  aruco_rotation_sigma_deg: 2.0
  aruco_reprojection_scale_px: 0.5
  # Keypoint confidence: pixel noise deprojected at the wrist's depth, and
  # the depth noise of a stereo camera (this at 1 m, growing with depth^2),
  # together divided by the keypoint's confidence.
  keypoint_pixel_sigma_px: 1.5
  keypoint_depth_sigma_at_1m: 0.004
  # Constant-velocity filter: white-acceleration process noise, and the
  # velocity deviation at a (re)start.
  acceleration_sigma: 0.2
  angular_acceleration_sigma: 0.4
  initial_speed_sigma: 0.3
  initial_angular_speed_sigma: 0.5
  # The approach to a moving box aims where the box will be at the grasp:
  # its via-poses are carried with the estimate's velocity, at most this far
  # ahead, s (drake_lfd.perception.moving_grasp).
  approach_lead: 0.5
  # The largest share of a measurement's disagreement with the prediction the
  # estimate takes in one tick.  After a gap the filter trusts the first
  # measurement back almost fully; taken in one tick, that correction (a
  # degree or two, a centimetre) made the palms jump and the IK lag by up to
  # 9 mm.  Held to this share, it is spread over a few ticks.
  max_gain: 0.3
