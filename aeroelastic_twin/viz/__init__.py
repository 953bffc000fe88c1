"""Visualisation at the edge: matplotlib plots (one Agg set-up), Rerun recordings, the
diagnosis report and the live session's report.

The only subpackage that imports matplotlib (lazily, when a plot is made) or rerun; it
may import the core and `bags`, never rclpy.
"""
