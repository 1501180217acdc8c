# expect: -  (top level must be a mapping of sections)
just a sentence, not a config
