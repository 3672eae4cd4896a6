"""rbot_sim: rbot-sim (sensor data with a known ground truth over real topics) and the demo nodes."""
