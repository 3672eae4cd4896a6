"""rbot_bag: rbot-bag record, play, info, reindex and convert for rosbag2 bags (mcap, db3). Tests replay bags into
nodes with rbot_testing (the test kit), which builds on this package."""

import pathlib

#: Fast DDS profile (large shared-memory segment) for pipelines with full depth clouds; see the file's comment.
LARGE_DATA_PROFILE = pathlib.Path(__file__).with_name("fastdds_large_data.xml")
