# expect: current.speed
current:
  speed: {value: 0.2, unit: m/s}
