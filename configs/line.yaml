# The paper's straight-line following task: a 150 m line heading north from the origin, the AUV
# starting 5-15 m to either side. Every key is optional: what is not set here takes its default
# from auv_sil/sections/ (one module per section, each key documented there).
vehicle:
  model: fossen          # fossen (default) | prestero | nomoto
  rudder_limit_deg: 20
  cruise_speed: 1.5
sensors:
  heading_noise_deg: 0.5
  position_rate_hz: 1.0
  position_noise_m: 1.0
current:
  speed: 0.0             # m/s; benchmark levels 0, 0.2, 0.5
  direction_deg: 90
sim:
  control_period_s: 0.1
path:
  task: line
  direction_deg: 0
  length_m: 150
guidance:
  lookahead_m: 10        # the paper's L
episode:
  start_offset_min_m: 5
  start_offset_max_m: 15
  max_steps: 1500
  corridor_m: 40
agent:
  kind: dqne             # dqne | dqnh | dqnhe
  preset: improved       # paper | improved
  rudder_actions_deg: [-20, -10, -5, 0, 5, 10, 20]
