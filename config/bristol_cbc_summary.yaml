# Measured limit cycles of the Bristol flutter rig (model-1 configuration), held by
# control-based continuation (Lee, Barton, Renson). Heave amplitudes in metres from the
# authors' own summary (control-target amplitude in volts * 0.18 m/V), as listed in
# data/bristol-flutter-rig/README.md. Pitch amplitudes were not summarised.
name: bristol_cbc_model1
lco:
  - {speed_mps: 14.9, plunge_amplitude_m: 0.0196, branch: stable}
  - {speed_mps: 15.6, plunge_amplitude_m: 0.0251, branch: stable}
  - {speed_mps: 16.5, plunge_amplitude_m: 0.0322, branch: stable}
  - {speed_mps: 17.3, plunge_amplitude_m: 0.0448, branch: stable}
  - {speed_mps: 14.9, plunge_amplitude_m: 0.0158, branch: unstable}
  - {speed_mps: 15.7, plunge_amplitude_m: 0.0117, branch: unstable}
  - {speed_mps: 16.5, plunge_amplitude_m: 0.0109, branch: unstable}
  - {speed_mps: 17.2, plunge_amplitude_m: 0.0078, branch: unstable}
