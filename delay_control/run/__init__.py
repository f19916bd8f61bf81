"""``delay-control run``: one experiment through the ROS 2 stack, recorded and summarised.

The plan (:mod:`.plan`), the orchestrator (:mod:`.orchestrator`) with its connection check
(:mod:`.connect`), child processes (:mod:`.procs`), its own node (:mod:`.supervisor`), the
recorder (:mod:`.recorder`) and the summary (:mod:`.summary`).  What a run does, step by step,
and its exit codes: doc/run.md.
"""
