# expect: sensors.heading_noise_deg
sensors:
  heading_noise_deg: -0.5
