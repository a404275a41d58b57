"""Bags (rosbag2 folders, MCAP): the writer and its type store, recovery of a killed writer's
bag (``reindex``), and reading a bag's messages back by stamp, fast (``steplog.StepLog``)."""
