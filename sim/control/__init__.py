"""Controllers: turn targets (a lane centre, a leader, waypoints) into accelerations.

``idm`` (longitudinal), ``pid`` (lateral), ``waypoints`` (both axes, LLM-trajectory
mode) and ``mobil`` (lane-change incentive and safety, used by the MOBIL baseline).
They never decide (policies do) and never integrate (``sim.vehicle`` does).
"""
