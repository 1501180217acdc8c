# expect: link.system_id
link:
  system_id: 300
