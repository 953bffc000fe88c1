# Seed rig of Abdelkefi, Vasconcellos, Nayfeh & Hajj, Nonlinear Dyn 71:159-173 (2013),
# Table 1, with the identified pitch-spring coefficients k_a1 = 3.95, k_a2 = 107 (SI).
# Units: see docs/physics.md (SI throughout).
name: abdelkefi2013
description: Virginia Tech pitch-plunge rig (seed paper, Table 1)
rig:
  b: 0.0325        # m, semi-chord
  a: -0.5          # semi-chords, elastic axis behind mid-chord
  rho: 1.204       # kg/m^3
  m_w: 1.0662      # kg, wing mass
  m_T: 3.836       # kg, total plunging mass
  I_a: 0.0004438   # kg m^2
  c_a: 0.0115      # kg m^2/s
  c_h: 0.011       # kg/s
  k_a0: 0.942      # N m/rad
  k_h: 895.10      # N/m
  x_a: 0.5         # semi-chords
  span: 0.6        # m
aerodynamics:
  model: unsteady
  indicial: jones
effects:
  pitch_quadratic_stiffness: {k_a1: 3.95}    # N m/rad^2
  pitch_cubic_stiffness: {k_a2: 107.0}       # N m/rad^3
