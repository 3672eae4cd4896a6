"""my_robot_tests: an example of topic-level tests written with rbot_testing (the tests are in ../test)."""
