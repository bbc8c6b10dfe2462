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
  acceleration_sigma: 0.3
  angular_acceleration_sigma: 0.5
  initial_speed_sigma: 0.3
  initial_angular_speed_sigma: 0.5
