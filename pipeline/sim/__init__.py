"""The simulator behind ``drift-data simulate``: procedural worlds, a teleoperated Husky, a VLP-16.

Its only products are bag files (ROS 1 .bag, rosbag2 sqlite3/mcap folders, standalone
.mcap) plus ground-truth side files; the rest of the pipeline never imports it.
Entry point: :func:`pipeline.sim.api.simulate`.
"""
