# University of Bristol pitch-plunge flutter rig, model 1 WITHOUT its nonlinear pitch spring
# (k_alpha2 = k_alpha3 = 0): the baseline of the discrepancy example. Parameters identified by
# K. H. Lee, D. A. W. Barton, L. Renson ("Analysis of self-excited flutter oscillations
# with control-based continuation"); see data/bristol-flutter-rig/README.md.
name: bristol_model1_linear
description: Bristol flutter rig, model 1 linear structure (the authors' pitch spring removed)
rig:
  b: 0.15          # m
  a: -0.5          # semi-chords
  rho: 1.204       # kg/m^3
  m_w: 5.3         # kg
  m_T: 16.9        # kg
  I_a: 0.1724      # kg m^2
  c_a: 0.5628      # kg m^2/s
  c_h: 14.5756     # kg/s
  k_a0: 54.1162    # N m/rad
  k_h: 3529.4      # N/m
  x_a: 0.24        # semi-chords
  span: 1.0        # m (not used by the section model)
aerodynamics:
  model: unsteady
  indicial: jones
effects: {}   # linear: `aeroelastic-twin diagnose` finds the pitch spring (docs/discrepancy.md)
