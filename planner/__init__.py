"""uavfl planner: RRT* over the learned outage map, served over HTTP."""
