# The node graph's own parameters (ROS 2 parameter file, per node). The physical scenario is
# in table1.yaml; give both:  --ros-args --params-file table1.yaml --params-file testbed.yaml
# `adl-slew bringup` and launch/testbed.launch.py add `mode`, `use_sim_time`, the controller,
# the seed and the output file per run (lockstep: simulation time from plant_sim's /clock).
# These entries are node-specific, and ROS 2 lets a node-specific entry win over a `-p` given
# after it (which is a wildcard entry, merged into table1.yaml's `/**`): to change one of them
# give a later --params-file, not `-p`.
/**/plant_sim:
  ros__parameters:
                                  # (released when they come back; trips counted)
    clock_period_s: 0.01          # lockstep: /clock every 10 ms of simulation time
/**/adl_controller:
  ros__parameters:
    estimate_timeout_s: 30.0      # lockstep: longest wall-clock wait for an estimate
/**/recorder:
  ros__parameters:
    flush_period_s: 0.1           # MCAP chunks reach the file at least this often (at 1 kHz
                                  # a 32 KiB chunk fills in ~55 ms first): a killed recorder
                                  # loses at most about this much (goal <= 0.2 s)
    poll_period_s: 0.01           # received messages are written every 10 ms
