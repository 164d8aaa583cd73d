"""MAVLink: simulated vehicles, the ground-side hand-off, HIL bridges. NED lives only here (see frames.py)."""
