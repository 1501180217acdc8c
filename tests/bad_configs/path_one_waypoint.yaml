# expect: path.waypoints
path:
  task: waypoints
  waypoints: [[0, 0]]
