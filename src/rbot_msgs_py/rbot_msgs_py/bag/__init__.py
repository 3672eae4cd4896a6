"""rbot-bag: record, play and inspect rosbag2 (v9, mcap) bags; see the submodules."""
import pathlib

#: Fast DDS profile (large shared-memory segment) for pipelines with full depth clouds; see the file's comment.
LARGE_DATA_PROFILE = pathlib.Path(__file__).with_name("fastdds_large_data.xml")
