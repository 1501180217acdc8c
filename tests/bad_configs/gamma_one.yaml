# expect: agent.gamma
agent:
  gamma: 1.0
