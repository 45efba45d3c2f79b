"""Plant, motors, encoders, IR sensors and carried object; the simulator node."""
