"""DRIFT, its baselines and ablations behind one planner interface."""
