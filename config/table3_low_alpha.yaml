# Table 3 at 100 ms input delay, with alpha lowered: the gains of the README's explanation of Table 3
# ("Results"), not the gains the paper's results imply (those are table3.yaml's).
# alpha (PD+CTR) and alpha1 (PID+CTR) are 10.377 on both links, one step of tune's grid below
# table3.yaml's 18.626 on link 1; ka/kb keep table3.yaml's ratio between the links and are as large
# as leaves every cell of Table 3 a gain margin of 1.2 (sweep --margins: the smallest is 1.19 on
# its grid); alpha2 as table3.yaml. Run: delay-control sweep --table 3 --gains table3_low_alpha.yaml --margins
# Loads unchanged with `--ros-args --params-file`.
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
      kb: [43.13, 1.139]
      alpha: [10.377, 10.377]
    pid_ctr:
      ka: [43.13, 1.139]
      alpha1: [10.377, 10.377]
      alpha2: [0.25, 0.25]
