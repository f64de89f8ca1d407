# Disturbance node parameters: the defaults of quad_rl.disturbances (their dataclasses are the
# source; test_disturbances checks this file equals them). Units are in the names: _n newton,
# _mps m/s, _s seconds, _rad radians, _kt knots, _ft feet, _m metres. World frame ENU.
# `models` lists the instances summed each step: a model name (sine, square, random_step,
# gaussian, dryden, arma_wind) or the name of a section with a `model: <name>` key, e.g.
#   sine_z: {model: sine, axis: z}
# arma_wind.ar and arma_wind.ma default to []: a ROS parameter file reads [] as unset, so they
# are left out here (p: 1 with no ar is the AR(1) calibrated by correlation_time_s).
# /**/disturbance: the disturbance node in any namespace (rcl matches full node names: a bare
# `disturbance:` would reach /disturbance only).
/**/disturbance:
  ros__parameters:
    models: [dryden]
    seed: 0
    sine:
      amplitude_n: 0.05
      period_s: 2.0
      phase_rad: 0.0
      axis: x
    square:
      amplitude_n: 0.05
      period_s: 4.0
      phase_rad: 0.0
      axis: x
    random_step:
      hold_range_s: [0.5, 2.0]
      amplitude_range_n: [-0.06, 0.06]
      axis: x
    gaussian:
      sigma_n: [0.03, 0.03, 0.03]
    dryden:
      w20_kt: 15.0
      wind_direction_rad: 0.0
      mean_wind_mps: [0.0, 0.0, 0.0]
      shear_enabled: true
      shear_roughness_ft: 0.15
      shear_min_altitude_ft: 3.0
      turbulence_enabled: true
      min_airspeed_mps: 0.5
      gust_amplitude_mps: [1.0, 0.0, 0.0]
      gust_length_m: 2.0
      gust_start_s: 2.0
    arma_wind:
      p: 1
      q: 0
      correlation_time_s: 2.0
      mean_mps: [1.0, 0.0, 0.0]
      std_mps: [1.0, 1.0, 0.3]
