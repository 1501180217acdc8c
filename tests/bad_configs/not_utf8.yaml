# expect: -  (the file is not UTF-8 text)
vehicle:
  rudder_limit_deg: 20  # ÿþý
