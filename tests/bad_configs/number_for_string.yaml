# expect: link.master
link:
  master: 14540
