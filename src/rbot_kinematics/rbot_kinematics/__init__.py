"""rbot_kinematics: Rigid-body motion, screws and product-of-exponentials forward kinematics; the fk_node."""
