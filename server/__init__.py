"""uavfl server: the GBS-side Flower ServerApp and the local federation launcher."""
