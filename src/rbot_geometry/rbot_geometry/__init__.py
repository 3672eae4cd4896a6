"""rbot_geometry: the rigid-body maths every other rbot package builds on (pure numpy, no ROS).

Modules (RBOT101 ch. 3.1.3 and 5):
- ``so3``: rotations as matrices; hat, vee, exp, log (Rodrigues), and the checks;
- ``se3``: rigid transforms; hat, vee, exp, log, inverse, compose, act, adjoint, ad, ``check_rigid``;
- ``rotations``: quaternions (w, x, y, z), axis-angle, Euler angles, and their conversions;
- ``screws``: screw axes, twists ``[ω; v]`` and wrenches ``[m; f]``, pitch and the reciprocal product;
- ``errors``: ``GeometryError`` and its subclasses ``ShapeError`` and ``NotRigidError`` (all ``ValueError``).

Composition rule, written once: ``T_a_b @ T_b_c == T_a_c``; ``T_a_b`` maps points in frame b into frame a.
Import the modules (``from rbot_geometry import se3, so3``); nothing is re-exported here.
"""
