"""Physics: the rig's parameters, aerodynamics, physical effects, equations of motion
and linear flutter analysis (docs/physics.md, docs/model.md).

The bottom layer. Imports only numpy, scipy, yaml and `aeroelastic_twin.errors`.
"""
