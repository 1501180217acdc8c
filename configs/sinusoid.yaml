# The paper's sinusoid following task: y = A sin(2 pi x / lambda) along north, two periods.
# lambda = 100 m, not shorter: the REMUS 100 model's tightest turn at 20 deg rudder has a ~16 m
# radius, and a sinusoid's tightest curvature radius is lambda^2 / (4 pi^2 A) (9 m at 60 m, 25 m
# at 100 m), so a shorter wave cannot be followed by any controller at 1.5 m/s.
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
path:
  task: sinusoid
  direction_deg: 0
  amplitude_m: 10
  wavelength_m: 100
  length_m: 200
guidance:
  lookahead_m: 10
episode:
  start_offset_min_m: 5
  start_offset_max_m: 15
  max_steps: 2000
  corridor_m: 40
agent:
  kind: dqne
  preset: improved
  rudder_actions_deg: [-20, -10, -5, 0, 5, 10, 20]
