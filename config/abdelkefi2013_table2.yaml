# Measured flutter point of the seed rig: Abdelkefi, Vasconcellos, Nayfeh & Hajj,
# Nonlinear Dyn 71:159-173 (2013), Table 2 ("Experimental results" column).
# The paper's text gives no LCO amplitudes as numbers (only figures 7-12), so none are
# listed here. Units in the key names. Used as: aeroelastic-twin diagnose
#   --measured config/abdelkefi2013_table2.yaml --model config/... (quasi-steady) --out DIR
name: abdelkefi2013_table2
flutter_speed_range_mps: [10.89, 10.92]   # 10.89 < U_f < 10.92 m/s
flutter_frequency_hz: 2.63                # Hz
