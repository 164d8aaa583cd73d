"""MuJoCo simulation: maps extruded into scenes, airframes, multi-drone physics, sensors.

The contract other layers build on is in README.md beside this file.
"""
