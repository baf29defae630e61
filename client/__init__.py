"""uavfl client: a UAV as a Flower ClientApp backed by a long-running UAV process."""
