"""auv-sil: shared pieces of the stack (command line, configuration, MAVLink wire, geodesy)."""
