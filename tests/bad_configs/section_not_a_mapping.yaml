# expect: sim
sim: 10
