# Table 3 at 100 ms input delay.
# Gains from `delay-control tune --table 3 --write` (the procedure: README, "Tuning";
# delay_control/core/tune.py). Loads unchanged with `--ros-args --params-file`.
# One gain set for the whole table, as the paper's: every cell of Table 3 but -100 % (the traditional controller runs there) must finish;
# these are the gains the paper's results imply (README, "Results").
/**:
  ros__parameters:
    joint_names: [joint1, joint2]
    rate_hz: 1000.0
experiment:
  ros__parameters: {duration: 20.0, clock: wall, label: ''}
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
  ros__parameters: {delay: 0.1}
trajectory_generator:
  ros__parameters: {profile: paper}
predictor_controller:
  ros__parameters:
    controller: pd_ctr
    assumed_delay: 0.1
    loop_delay: 0.001
    torque_policy: abort
    pd_ctr:
      kb: [18.932, 0.5]
      alpha: [18.626, 60.0]
    pid_ctr:
      ka: [18.932, 0.5]
      alpha1: [18.626, 60.0]
      alpha2: [0.25, 0.25]
