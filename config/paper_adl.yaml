# The paper's ADL as printed (Sec. II): t* at 40 % of the allowable moment, DL from eq (11),
# no second-mode split, no mid-coast or hold correction, no limit margin, no refinement of the
# estimate. Give it after table1.yaml, with the ETFE estimator:
#   adl-slew bringup --controller adl --estimator etfe --params-file config/paper_adl.yaml
# (the same as `adl-slew simulate --controller adl --paper` offline).
/**:
  ros__parameters:
    controller:
      adl_dl_rule: eq11
      adl_mode2_shaping: false
      adl_mid_coast_correction: false
      adl_hold_correction: false
      adl_hold_mode2_pulse: false
      limit_margin_ratio: 0.0
      trigger_fraction: 0.4
    estimator:
      name: etfe
      refine_delay_s: 0.0
      refine_hold_delay_s: 0.0
      refine_late_delay_s: 0.0
