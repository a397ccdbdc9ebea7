rosbag2_bagfile_information:
  version: 9
  storage_identifier: mcap
  duration:
    nanoseconds: 3990000000
  starting_time:
    nanoseconds_since_epoch: 1702520000020000000
  message_count: 801
  topics_with_message_count:
  - topic_metadata:
      name: /fbg/wavelengths
      type: std_msgs/msg/Float32MultiArray
      serialization_format: cdr
      offered_qos_profiles:
      - history: keep_last
        depth: 1
        reliability: reliable
        durability: transient_local
        deadline:
          sec: 9223372036
          nsec: 854775807
        lifespan:
          sec: 9223372036
          nsec: 854775807
        liveliness: automatic
        liveliness_lease_duration:
          sec: 9223372036
          nsec: 854775807
        avoid_ros_namespace_conventions: false
      type_description_hash: RIHS01_0599f6f85b4bfca379873a0b4375a0aca022156bd2d7021275d116ed1fa8bfe0
    message_count: 1
  - topic_metadata:
      name: /fbg/spectra
      type: sensor_msgs/msg/Image
      serialization_format: cdr
      offered_qos_profiles:
      - history: keep_last
        depth: 10
        reliability: reliable
        durability: volatile
        deadline:
          sec: 9223372036
          nsec: 854775807
        lifespan:
          sec: 9223372036
          nsec: 854775807
        liveliness: automatic
        liveliness_lease_duration:
          sec: 9223372036
          nsec: 854775807
        avoid_ros_namespace_conventions: false
      type_description_hash: RIHS01_d31d41a9a4c4bc8eae9be757b0beed306564f7526c88ea6a4588fb9582527d47
    message_count: 400
  - topic_metadata:
      name: /mocap/markers
      type: geometry_msgs/msg/PoseArray
      serialization_format: cdr
      offered_qos_profiles:
      - history: keep_last
        depth: 10
        reliability: reliable
        durability: volatile
        deadline:
          sec: 9223372036
          nsec: 854775807
        lifespan:
          sec: 9223372036
          nsec: 854775807
        liveliness: automatic
        liveliness_lease_duration:
          sec: 9223372036
          nsec: 854775807
        avoid_ros_namespace_conventions: false
      type_description_hash: RIHS01_af0cc36d190e104d546d168d6b39df04fa4b4ccecf59cb4c9ed328d3d5004aa0
    message_count: 400
  compression_format: ''
  compression_mode: ''
  relative_file_paths:
  - setup0_session700_0.mcap
  files:
  - path: setup0_session700_0.mcap
    starting_time:
      nanoseconds_since_epoch: 1702520000020000000
    duration:
      nanoseconds: 3990000000
    message_count: 801
  custom_data:
    edgefbg.session: '700'
    edgefbg.setup: '0'
    edgefbg.sensor: '0'
    edgefbg.meta: '{"config": {"fiber": {"azimuth_spread_deg": 5.0, "bragg_first_nm":
      815.0, "bragg_last_nm": 868.0, "bragg_spread_nm": 0.15, "grating_azimuth_deg":
      [180.0, 90.0, 0.0], "grating_birefringence": 0.0001, "grating_length": 0.001,
      "grating_pdr": 0.15, "grating_radius_um": 2.0, "length": 0.3, "n_eff": 1.452,
      "n_segments": 60, "plane_s": [0.03, 0.09, 0.15, 0.21, 0.27], "reflectivity":
      0.12, "reflectivity_spread": 0.25, "sensitivity_spread": 0.2}, "hardware_seed":
      0, "mocap": {"dropout": 0.002, "marker_offset": 0.002, "markers": 21, "noise":
      0.0002}, "name": "paper", "nuisance": {"analyser_angle_deg": 180.0, "back_reflection":
      0.5, "base_twist_deg": 15.0, "connector_loss_db": 1.0, "input_polarization_deg":
      180.0, "lead_retardance_rad": 3.0, "session_gain": 0.02, "session_noise_log_sd":
      0.0, "session_polarization_deg": 3.0, "session_temperature_k": 1.5, "session_twist_deg":
      1.5, "session_wavelength_offset_nm": 0.015, "setup_wavelength_offset_nm": 0.03,
      "temperature_drift_k": 0.3, "twist_drift_deg": 0.5, "twist_rate_deg_per_m":
      30.0, "wavelength_drift_nm": 0.01}, "optics": {"bend_birefringence_coeff": 0.134,
      "bend_optics_scale": 1.0, "cladding_index": 1.4525, "core_radius_um": 2.3, "dc_index":
      0.0002, "extra_loss_db_per_m": 0.8, "extra_loss_lambda_nm": 40.0, "extra_loss_ref_curv":
      20.0, "fiber_radius_um": 62.5, "jones_segment_stride": 2, "macrobend_scale":
      1.0, "mode_shift_um_per_inv_m": 0.0017, "na": 0.12, "sensitivity_scale": 3.0,
      "strain_optic": 0.78, "stress_factor": 1.27, "thermo_optic_per_k": 7.25e-06,
      "twist_rotation_g": 0.15}, "sensor": {"azimuth_offset_deg": 20.0, "azimuth_spread_deg":
      5.0, "bragg_offset_nm": 0.8, "bragg_order": "planes", "bragg_spread_nm": 0.3,
      "plane_spread_m": 0.002, "reflectivity_spread": 0.3, "sensitivity_spread": 0.3,
      "setups_per_sensor": 1000}, "shape": {"burn_in": 10.0, "control_width": 0.016,
      "curvature_rms": 2.8, "envelope_sigma": 1.0, "envelope_time_constant": 2.5,
      "max_curvature": 45.0, "n_control": 31, "session_scale_sd": 0.0, "time_constant":
      0.9}, "source": {"center_drift_nm": 0.15, "center_nm": 840.0, "degree_of_polarization":
      0.85, "fwhm_nm": 45.0, "power_drift": 0.004, "ripple_db": 0.1, "ripple_period_nm":
      2.3}, "spectrometer": {"adc_bits": 16, "background_fraction": 0.03, "dark_counts":
      300.0, "dark_pattern": 20.0, "dark_reference_frames": 50, "electrons_per_count":
      2.0, "instrument_fwhm_nm": 0.8, "pdl": 0.2, "pdl_slope_per_nm": 0.002, "peak_counts":
      30000.0, "prnu": 0.007, "read_noise_e": 30.0, "wavelength_jitter_nm": 0.002},
      "start_ns": 1700000000000000000}, "first_sensor": 0, "first_setup": 0, "preset":
      "paper", "rate_hz": 100.0, "real_shapes": null, "seconds": 4.0, "seed": 7, "sensor":
      0, "sensors": 1, "session": 700, "sessions_per_setup": 100, "setup": 0, "setups":
      2, "source": "edgefbg_ros.sim"}'
  ros_distro: jazzy
