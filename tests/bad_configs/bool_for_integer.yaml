# expect: episode.max_steps
episode:
  max_steps: true
