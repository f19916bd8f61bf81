"""Analysis of recorded runs (rosbag2 MCAP bags): report, replay, resim, play.

* :mod:`.recording` reads a bag's topics into numpy arrays in one pass;
* :mod:`.metrics` computes tracking error, loop timing, gaps and the measured delay;
* :mod:`.report` assembles per-bag reports, the side-by-side table and figures;
* :mod:`.replay` feeds recorded inputs through a core controller;
* :mod:`.resim` re-simulates a bag's configuration offline;
* :mod:`.play` publishes a bag into ROS (the only module that imports rclpy).

Nothing but :mod:`.play` needs ROS: bags can be analysed on any laptop.
"""
