"""``delay-control run``: one experiment through the ROS 2 stack, recorded, summarised.

::

    delay-control run [--config FILE] [--controller NAME] [--delay S] [--assumed-delay S]
                      [--duration S] [--clock wall|lockstep] [--plant sim|external]
                      [--single-process] [--out DIR]

What it does
    The configuration file is a ROS parameter file (default ``config/default.yaml``);
    the flags override it (a new ``--delay`` without ``--assumed-delay`` makes the
    predictor assume the new delay).  The merged, checked configuration is written to
    ``<out>/params.yaml`` and every node is started with ``--ros-args --params-file`` on
    it, each in its own process (``--single-process``: all four on one executor, via
    ``delay_control.nodes.compose``), plus the recorder
    (:mod:`delay_control.run.recorder`).  Every process gets
    ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and a ROS domain of the run's own
    (:func:`delay_control.ros_env.claim_domain`) unless ``ROS_DOMAIN_ID`` is set; its
    output goes to ``<out>/logs/<node>.log``.  The relay is remapped
    ``input:=effort_command``, ``output:=effort_controller/commands``.

Clock modes
    ``wall``: 1 kHz on the wall clock; the predictor assumes ``assumed_delay +
    loop_delay`` (``loop_delay`` from the config, 1 ms by default: one sample of
    read-compute-write).  ``lockstep``: the plant publishes ``/clock`` and steps once per
    command, exactly ``duration * rate`` times (a 2 s run records exactly 2000
    joint_states, references, commands, relay outputs and /clock messages, and equals
    the offline core to 1e-9 rad); ``loop_delay = 0``, the relay shifts by whole samples,
    the controller steps on each state, the generator on each /clock, and every node
    but the plant uses sim time.

Start and stop (:mod:`delay_control.run.orchestrator`)
    Every node starts paused (``start_paused``) and publishes nothing until the
    orchestrator has seen, in the ROS graph, every node and every edge connected -
    including each publisher matched with every subscriber, and the recorder with every
    publisher - so the recording misses nothing.  Then it calls each node's ``~/start``:
    wall clock in the order plant, relay, controller, generator, so the generator's first
    sample is the trajectory's ``t = 0`` and the duration counts from it (the arm sits
    at rest for the few ms before, and the metrics start at ``t = 0`` by matching
    stamps).  At the end each node's ``~/stop`` ends its publishing and returns the exact
    number of messages it published; the recorder is drained to those counts, then the
    processes get SIGINT (then SIGTERM, SIGKILL) and the bag is closed.

Results in ``<out>/``
    ``bag/`` (rosbag2 MCAP: joint_states, reference, effort_command,
    effort_controller/commands, /diagnostics, /clock in lockstep; the configuration and
    the run's flags stored in it), ``summary.json`` and the printed summary (RMS and
    maximum error per link in degrees, peak torques, the delay actually applied, loop
    timing, drops, published against recorded counts), ``run_error.png`` and
    ``run_torque.png``, ``params.yaml``, ``logs/``.

Exit status
    0: completed.  1: a node died, aborted at a torque limit (``torque_policy=abort``;
    seen in its diagnostics), or did not come up in ``--startup-timeout`` - the run ends
    at once, the message names the node and shows the tail of its log, and the bag keeps
    everything up to then.  130: Ctrl-C; everything is stopped cleanly and the bag is
    complete.  2: a configuration or flag error, reported before anything starts.

A real drive: ``--plant external``
    No plant_sim is started; the controller and the relay run against whatever drive
    publishes ``joint_states`` (sensor_msgs/JointState, e.g. ros2_control's
    ``joint_state_broadcaster``) and subscribes to ``effort_controller/commands``
    (std_msgs/Float64MultiArray in ``joint_names`` order, e.g. an effort
    ``forward_command_controller`` named ``effort_controller``).  Bring the drive up
    first, on the same ROS domain (set ``ROS_DOMAIN_ID`` to the drive's: the run then
    does not claim one) and with discovery on localhost; the run waits until the drive's
    joint_states publisher and command subscriber appear in the graph, then starts as
    above (wall clock only; the drive's own counts are not known, so only our nodes'
    messages are checked for loss).  ``joint_names`` in the config must be the drive's
    joint names; the torque limits in the config are the controller's.

Through ROS, a whole table: ``delay-control sweep --table N --through-ros``
    (:mod:`delay_control.run.sweep`) runs every cell of a paper table in lockstep (one
    process for the nodes by default), one bag per cell, beside the paper's and the
    offline core's numbers.
"""
