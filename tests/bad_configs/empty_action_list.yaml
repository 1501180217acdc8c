# expect: agent.rudder_actions_deg
agent:
  rudder_actions_deg: []
