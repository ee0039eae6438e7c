"""drift-data: robot logs to labelled DRIFT training shards."""

from pipeline import numerics as _numerics

# before anything imports numpy: one floating-point path on every AVX2 x86-64 machine
# (pipeline/numerics.py)
_numerics.pin()

__version__ = "0.1.0"
