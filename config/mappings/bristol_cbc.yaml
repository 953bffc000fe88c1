# Bristol pitch-plunge flutter rig, control-based continuation files
# (data/bristol-flutter-rig/model1/CBC_{stable,unstable}_vXX_Y.mat; see its README).
# data rows: 0 heave (V; m = V * 0.18), 1 control target (V), 2 actuator force (V),
# 3 pitch angle (rad), 4 phase of the control target (rad). 100000 samples at 5 kHz.
# The rig has no accelerometer: the imported session has no accelerometer/plunge topic.
description: Bristol flutter rig, model 1, CBC limit-cycle records
format: mat
time: {rate_hz: 5000.0, start_s: 0.0}
airspeed: {variable: Wind_sped}      # m/s, one scalar per file
airspeed_rate_hz: 20.0
channels:
  plunge: {variable: data, row: 0, scale: 0.18}   # heave volts -> m
  pitch: {variable: data, row: 3, angle: true}    # rad (encoder zero is not rest: ~0.71)
derive_rates: true                   # h', alpha' by central differences (not measured)
metadata: [Wind_sped, freq_actual, amplitude, mean_pos, success]
