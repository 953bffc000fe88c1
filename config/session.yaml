# ROS parameters of the live twin nodes (ros2 run aeroelastic_twin <node> --ros-args
# --params-file config/session.yaml, or launch/twin.launch.py). Every parameter, unit and
# range: docs/interfaces.md. Keys are `/**/<node>` so that the file works under any
# namespace (e.g. --ros-args -r __ns:=/rig1); `/**` applies to every node.
# `aeroelastic-twin session` writes its own files like this one into <output>/params/.
/**:
  ros__parameters:
    rig_config: abdelkefi2013.yaml        # rig model (path or name in config/)
/**/simulator:
  ros__parameters:
    time_factor: 1.0                      # simulated s per wall s
    publish_clock: true                   # /clock = newest sample stamp (one time base)
    wait_for_subscribers: 0               # e.g. 3 with estimator, rerun_logger, recorder
    # schedule through flutter (U_f = 10.90 m/s on abdelkefi2013): dwells of 40 s
    schedule.speeds_mps: [8.0, 9.0, 10.0, 10.5, 11.5]   # m/s
    schedule.dwell_s: 40.0                # s
    schedule.ramp_s: 1.0                  # s
    plucks.each_dwell_m: 0.003            # m, plunge pluck at every dwell start
    turbulence.intensity_mps: 0.01        # m/s, Dryden vertical gust std
    turbulence.length_m: 0.5              # m
    seed: 0
    sensors.encoder_rate_hz: 1000.0       # Hz
    sensors.accelerometer_rate_hz: 500.0  # Hz
    sensors.encoder_counts_per_rev: 65536
    sensors.accel_noise_std: 0.02         # m/s^2
    sensors.plunge_noise_std: 2.0e-5      # m
/**/estimator:
  ros__parameters:
    min_dwell_s: 20.0                     # s
    window_s: 60.0                        # s
    update_period_s: 1.0                  # s (sample time)
    warn_margin: 0.3                      # flutter margin 1 - q/q_f
    error_margin: 0.1
    time_factor: 1.0                      # the simulator's: scales the input freshness deadlines
/**/rerun_logger:
  ros__parameters:
    output: session.rrd
    serve: false
    serve_address: 127.0.0.1
/**/recorder:
  ros__parameters:
    use_sim_time: true                    # node clock follows the simulator's /clock
    output: ''                            # '' = ./bag_<timestamp>
    storage: mcap                         # or sqlite3
    flush_period_s: 1.0                   # s
    log_time: header                      # log time = header stamp (one time base)
