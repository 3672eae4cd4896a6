# Sent when a bag file is split: the file just closed, the one opened to continue playback, and who sent it.
string closed_file
string opened_file
string node_name
