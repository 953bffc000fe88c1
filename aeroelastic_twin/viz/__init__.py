"""Visualisation at the edge: matplotlib plots (one Agg set-up), Rerun recordings and
the diagnosis report.

The only subpackage that imports matplotlib or rerun.
"""
