"""uavfl: federated radio mapping and connectivity-aware path planning for cellular UAVs."""
