# A batch of transforms, each parent (header.frame_id) <- child (child_frame_id), as /tf and /tf_static carry them.
geometry_msgs/TransformStamped[] transforms
