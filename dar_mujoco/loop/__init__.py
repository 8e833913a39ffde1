"""The closed loop: scenarios (validated data), the reference, the sensor and the disturbance,
the plants, the one driver of every run, single runs (runner) and batches (batch), and their
results. Built on the robot's model, the controllers and the compiled core."""
