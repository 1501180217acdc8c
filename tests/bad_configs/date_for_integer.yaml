# expect: agent.seed
agent:
  seed: 2024-01-01
