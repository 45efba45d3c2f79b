"""Reference model, wheel servo and odometry; the controller node."""
