"""Flight control: cascaded PID, geometric SE(3) controller, mixer, waypoint follower, tuning."""
