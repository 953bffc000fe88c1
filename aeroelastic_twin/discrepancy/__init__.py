"""Discrepancy workflow: features of measured and simulated response, candidate effects,
their fit and ranking, and the diagnosis (docs/discrepancy.md).

Imports numpy, scipy, yaml and the core subpackages below it; the report with plots is
`viz/report.py`.
"""
