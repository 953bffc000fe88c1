"""Digital twin of a pitch-plunge aeroelastic wind-tunnel rig (ROS 2 Jazzy)."""

__version__ = "0.1.0"
