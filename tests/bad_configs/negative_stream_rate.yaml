# expect: sim.attitude_hz
sim:
  attitude_hz: -10
