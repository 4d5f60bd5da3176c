"""Synthetic survey logs: a seeded mission (`mission`), its seabed (`seabed`), its ROS messages
(`messages`) and the writers of MCAP / ROS 1 / ROS 2 logs (`writers`)."""
