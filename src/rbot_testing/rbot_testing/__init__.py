"""rbot_testing: a kit for topic-level tests of ROS 2 nodes, with plain pytest or with launch / launch_testing.

- :mod:`rbot_testing.playback`: play a bag losslessly once its topics have their subscribers (``BagPlayer``,
  ``play_and_collect``);
- :mod:`rbot_testing.collect`: collect topics with the QoS their publishers offer or the bag recorded;
- :mod:`rbot_testing.compare`: poses and transforms against the truth, in degrees and millimetres;
- :mod:`rbot_testing.processes`: nodes as child processes, always stopped;
- :mod:`rbot_testing.domain`: a ``ROS_DOMAIN_ID`` leased for the session, so that two runs never meet;
- :mod:`rbot_testing.plugin`: the pytest fixtures (loaded through the ``pytest11`` entry point);
- :mod:`rbot_testing.launch`: ``PlayBag``, the launch action (needs the ``launch`` package).

docs/testing.md shows a whole test. This module imports nothing, so the plugin stays cheap to load.
"""
