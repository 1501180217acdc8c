# expect: sensors.heading_noise_deg  (infinite noise is impossible)
sensors:
  heading_noise_deg: .inf
