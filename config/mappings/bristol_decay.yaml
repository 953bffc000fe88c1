# Bristol pitch-plunge flutter rig, free decay below flutter
# (data/bristol-flutter-rig/model1/Measured_data.mat; see its README).
# data rows: 0 pitch angle (rad), 1 heave (V; m = V * sen, sen = 0.18). 80000 samples, fs = 5000 Hz.
# No accelerometer on the rig: no accelerometer/plunge topic.
description: Bristol flutter rig, model 1, free decay at 16.4 m/s
format: mat
time: {rate_hz: 5000.0, start_s: 0.0}
airspeed: {variable: Wind_sped}      # m/s (16.4)
airspeed_rate_hz: 20.0
channels:
  pitch: {variable: data, row: 0, angle: true}    # rad
  plunge: {variable: data, row: 1, scale: 0.18}   # heave volts * sen -> m
derive_rates: true
metadata: [Wind_sped, fs, sen, w_a, w_h]
