"""Stand-ins for what the stack meets outside this package (a ros2_control drive), for tests and bench/."""
