# The paper's testbed (Table 1) and the default scenario, as a ROS 2 parameter file.
# Every node of adl_slew takes it with `--ros-args --params-file config/table1.yaml`, and the
# offline tools (`adl-slew ...`) load the same file: one source of truth. SI units as named,
# except slew_angle_deg which a person types.
/**:
  ros__parameters:
    plant:
      beam_length_m: 0.845            # l
      flexural_rigidity_n_m2: 0.175   # EI
      mass_per_length_kg_m: 0.0916    # rho = 9.16e-2
      hub_inertia_kg_m2: 0.14         # I_r
      hub_radius_m: 0.0338            # L
      tip_mass_kg: 0.0
      tip_inertia_kg_m2: 0.0
      damping_ratio: 0.0              # the paper neglects structural damping
      n_modes: 8                      # assumed modes; omega_1, omega_2 converged to 1e-9
      max_torque_n_m: 0.15
    sensors:
      # 1 V at the allowable moment, as in the paper (its "1 V (50%)").
      gauge_gain_v_per_n_m: 56.5
      gauge_offset_v: 0.0
      # 1 % of the bang-bang peak root moment (0.05580 N m) = 5.58e-4 N m, in volts.
      gauge_noise_v: 0.03153
      adc_bits: 12
      adc_min_v: -5.0
      adc_max_v: 5.0
      encoder_counts_per_rev: 65536
      rate_window_samples: 21         # causal Savitzky-Golay (quadratic) differentiator
    maneuver:
      slew_angle_deg: 60.0
      sample_rate_hz: 1000.0
      residual_window_s: 3.0
    controller:
      # The paper's setting: 50 % of the bang-bang peak in the accelerating half
      # (0.035381 N m on this plant), as an absolute value.
      allowable_root_moment_n_m: 0.01769
      # t* at 35 % of the allowable moment (the paper: 40 %): with the 7 % margin and the t3
      # split our t2 comes when the moment is at ~37 %, so 40 % would always be late.
      trigger_fraction: 0.22          # t* early enough for the estimate and the plan lead
      dl_ratio: 0.5                   # traditional DL
      ei_vtol_ratio: 0.05
      adl_dl_rule: estimator          # 'eq11' is the paper's rule
      adl_mode2_shaping: true         # false is the paper's shaper
      adl_mid_coast_correction: true  # t5 - t4 cancels the first half's first-mode residual
      adl_hold_correction: true       # the hold re-levelled for the gain identified in it
      adl_hold_gain_margin_ratio: 0.35  # until then, safe for a gain 35 % above the estimate
      adl_hold_mode2_pulse: true      # a dip in the hold cancels the first half's mode 2
      plausible_omega_min_ratio: 0.5
      plausible_omega_max_ratio: 2.0
      fallback_margin_ratio: 1.0
      limit_margin_ratio: 0.07         # design the hold for 93 % of the allowable moment
      residual_tolerance_ratio: 0.05  # residual_exceeded above 5 % of the allowable moment
      estimate_latency_s: 0.015       # the estimate is applied 15 ms after its window
      last_estimate_latency_s: 0.1    # the last refinement's, used from t4 on: 100 ms
      plan_lead_s: 0.015              # decisions take effect 15 ms after their data
      t4_lead_s: 0.05                 # t4, from the rigid state 50 ms ahead
    estimator:
      name: model_fit                 # 'etfe' is the paper's estimator
      etfe_n_fft: 1024
      search_min_ratio: 0.5
      search_max_ratio: 2.0
      gain_prior_ratio: 0.01          # mass properties and gauge calibration known to ~1 %
      refine_delay_s: 0.1             # second estimate 100 ms after t* (0: paper, none)
      refine_hold_delay_s: 0.25       # an estimate in the hold, for its correction (0: none)
      refine_late_delay_s: 0.45       # last estimate, for t4..t8 (0: none)
      free_fit_min_samples: 180       # refinements also fit gain and omega_2/omega_1 (0: never)
      mismatch_chi2: 30.0             # model_mismatch when the free fit is this much better
