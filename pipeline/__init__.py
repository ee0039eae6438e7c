"""drift-data: robot logs to labelled DRIFT training shards."""

__version__ = "0.1.0"
