"""autopilot_bridge"""

import auv_sil  # noqa: F401  (first: it pins numpy's BLAS kernel before numpy loads; auv_sil.numerics)
