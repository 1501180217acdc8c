# expect: sim.pwm_trim
sim:
  pwm_min: 1600
  pwm_trim: 1500
