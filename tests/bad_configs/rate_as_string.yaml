# expect: link.attitude_hz
link:
  attitude_hz: "10 Hz"
