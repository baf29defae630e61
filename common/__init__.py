"""uavfl common: the simulated cellular world shared by clients, server and planner."""
