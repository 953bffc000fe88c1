"""ROS 2 nodes: one module per executable (simulator, estimator, rerun_logger, recorder,
player, session) and ``ros_common`` (QoS profiles, parameters, stamps, clean shutdown).

The only subpackage that imports rclpy and ROS message packages. Nodes are thin shells:
they convert parameters and messages once and call the core; topic names, types and the
estimate's fields come from ``aeroelastic_twin.interface``. May import every other
subpackage except ``commands``; never matplotlib.
"""
import os

# The nodes solve small dense systems (6x6 matrix exponentials); OpenBLAS threads only
# contend on a small tunnel PC (measured on 2 cores: scipy's expm of a 6x6 took ms with
# threads, 0.06 ms with one). Set before numpy is first imported; a user's value wins.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
