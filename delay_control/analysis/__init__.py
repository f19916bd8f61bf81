"""Analysis of recorded runs (rosbag2 MCAP bags): report, replay, resim, play.

:mod:`.recording` finds a bag's topics and reads them (:mod:`.series` decodes them in one pass);
:mod:`.configured` says what the stored configuration ran; :mod:`.metrics` computes tracking error,
loop timing, gaps and the measured delay; :mod:`.report` assembles per-bag reports and figures,
:mod:`.report_formats` writes them; :mod:`.replay` feeds recorded inputs through a core controller;
:mod:`.resim` re-simulates a bag's configuration offline; :mod:`.play` publishes a bag into ROS
(the only module that imports rclpy: nothing else here needs ROS).
"""
