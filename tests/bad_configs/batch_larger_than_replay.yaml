# expect: agent.batch_size
agent:
  batch_size: 128
  replay_capacity: 64
  learning_starts: 0
