"""drift: train and evaluate DRIFT and its baselines on drift-data shards."""

# pipeline/__init__.py pins numpy's and OpenBLAS's floating-point path before numpy is
# imported (pipeline/numerics.py); import it first so that drift's processes take it too
import pipeline as _pipeline  # noqa: F401
