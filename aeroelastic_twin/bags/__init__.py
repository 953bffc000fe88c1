"""rosbag2 I/O: bulk CDR codec, storage writers, session reader and writer, simulated
sessions and measurement campaigns from bags (docs/bags.md).

The only subpackage that imports rosbags or mcap; it may import the core, never rclpy,
matplotlib or rerun.
"""
