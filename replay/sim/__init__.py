"""Synthetic and hostile survey logs: a seeded mission (`mission`), its seabed (`seabed`), its
ROS messages (`messages`), the writers of MCAP / ROS 1 / ROS 2 logs (`writers`), hostile
mutants of logs (`mutants`) and the capped runs that fuzz the tool with them (`harness`)."""
