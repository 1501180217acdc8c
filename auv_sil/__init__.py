"""auv-sil: shared pieces of the stack (command line, configuration, MAVLink wire, geodesy)."""

from auv_sil import numerics

numerics.pin()  # before numpy loads anywhere in the stack: the same run on any x86-64 host
