# expect: current.speed
current:
  speed: -0.2
