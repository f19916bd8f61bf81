# The main job: the paper's trajectory for 20 s, PD+CTR at 50 ms delay, wall clock.
# Gains from `delay-control tune --default --write` (the procedure: README, "Tuning";
# delay_control/core/tune.py): Table 1's procedure at 50 ms, plus margins for a loop
# through ROS (the actual delay 15% shorter or longer, for 40 s). Loads
# unchanged with `--ros-args --params-file`.
/**:
  ros__parameters:
    joint_names: [joint1, joint2]
    rate_hz: 1000.0
experiment:
  ros__parameters: {duration: 20.0, clock: wall, label: 'default: PD+CTR at 50 ms'}
plant_sim:
  ros__parameters:
    p1: 3.473
    p2: 0.196
    p3: 0.242
    fd: [5.3, 1.1]
    fs: [8.45, 2.35]
    torque_limit: [240.0, 20.0]
    substeps: 1
delay_relay:
  ros__parameters: {delay: 0.05}
trajectory_generator:
  ros__parameters: {profile: paper}
predictor_controller:
  ros__parameters:
    controller: pd_ctr
    assumed_delay: 0.05
    loop_delay: 0.001
    torque_policy: abort
    gain_schedule: table1
    gain_schedule_delay: 0.05
    pid:
      ka: [36.84, 1.8932]
      alpha1: [18.626, 10.377]
      alpha2: [4.0, 4.0]
    pid_ctr:
      ka: [271.442, 13.9495]
      alpha1: [18.626, 18.626]
      alpha2: [4.0, 4.0]
    pd:
      kb: [18.932, 0.9729]
      alpha: [33.429, 33.429]
    pd_ctr:
      kb: [271.442, 13.9495]
      alpha: [18.626, 60.0]
