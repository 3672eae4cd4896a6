"""rbot_bringup: compose every rbot node in one process (rbot-bringup), and the launch files."""
