"""Physics: the rig's parameters, aerodynamics, physical effects (one spec each),
equations of motion and linear flutter analysis (docs/physics.md, docs/model.md).

The bottom layer. Imports only numpy, scipy, yaml and the top-level helpers
(errors, resources).
"""
