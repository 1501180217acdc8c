# The paper's sinusoid following task.
# Every key is optional: what is not set here takes its default from auv_sil/sections/.
vehicle:
  model: fossen
  rudder_limit_deg: 20
  cruise_speed: 1.5
sensors:
  heading_noise_deg: 0.5
  position_rate_hz: 1.0
  position_noise_m: 1.0
current:
  speed: 0.0
  direction_deg: 90
sim:
  control_period_s: 0.1
