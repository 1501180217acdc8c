"""auv-sil's top floor: the command line (`auv-sil`), the launcher of `up`, tlog replay and the
netem relay. It stands on every other package; nothing below imports it (ARCHITECTURE.md)."""

import auv_sil  # noqa: F401  (first: it pins numpy's BLAS kernel before numpy loads; auv_sil.numerics)
