"""Discrepancy workflow: features of measured and simulated response, candidate effects,
their fit and ranking, the decision by evidence and the sequential discovery
(docs/discrepancy.md).

Modules, in dependency order: ``features`` (experiment as data, features), ``evaluation``
(settings, replay, model features, gap), ``candidates`` (names, scales, plausible ranges),
``results``, ``fit`` (score test, least squares, worker processes), ``diagnose`` (the
workflow), ``bifurcation`` (a campaign's measured bifurcation diagram, Hopf speed).

Imports numpy, scipy, yaml and the core subpackages below it; the report with plots is
`viz/report.py`, campaign input from bags `bags/campaign.py`.
"""
