# Universal Robots UR5e in rbot's YAML model format (product of exponentials, RBOT101 eq. 5.3.15).
#
# Derived by hand from the published DH parameters
#   d1 = 0.1625, a2 = -0.425, a3 = -0.3922, d4 = 0.1333, d5 = 0.0997, d6 = 0.0996  (metres)
# with ur_description's frame layout: base_link is the DH base frame turned by pi about z, so at the
# home pose (all joints 0) the arm stretches along +x of base_link.  ur5e.urdf is the same arm; the
# test suite checks that the URDF import of it equals this file to 1e-12.
#
# Format
#   name, base_frame, tip_frame
#   joints: in chain order. Each has name, type (revolute | prismatic), and either
#       axis: [wx, wy, wz] and, for revolute, point: [qx, qy, qz]   (both in base_frame, at home;
#             the screw axis is S = [w; -w x q] for revolute, [0; w] for prismatic, RBOT101 §5.3.6)
#     or
#       screw: [wx, wy, wz, vx, vy, vz]                              (space-frame [w; v])
#     and optional lower, upper (rad or m), velocity (rad/s or m/s); missing means unbounded.
#   frames: every link frame in chain order, base_frame first (it must be the identity).
#       name, after_joint (the last joint that moves the frame, or null for frames fixed to the
#       base), and the home pose in base_frame: xyz [m] and rpy [rad] with URDF's convention
#       R = Rz(yaw) Ry(pitch) Rx(roll).  The tip's home pose is the model's M.
name: ur5e
base_frame: base_link
tip_frame: tool0
joints:
  - {name: shoulder_pan_joint,  type: revolute, axis: [0, 0, 1],  point: [0, 0, 0.1625],
     lower: -6.283185307179586, upper: 6.283185307179586, velocity: 3.141592653589793}
  - {name: shoulder_lift_joint, type: revolute, axis: [0, 1, 0],  point: [0, 0, 0.1625],
     lower: -6.283185307179586, upper: 6.283185307179586, velocity: 3.141592653589793}
  - {name: elbow_joint,         type: revolute, axis: [0, 1, 0],  point: [0.425, 0, 0.1625],
     lower: -3.141592653589793, upper: 3.141592653589793, velocity: 3.141592653589793}
  - {name: wrist_1_joint,       type: revolute, axis: [0, 1, 0],  point: [0.8172, 0.1333, 0.1625],
     lower: -6.283185307179586, upper: 6.283185307179586, velocity: 3.141592653589793}
  - {name: wrist_2_joint,       type: revolute, axis: [0, 0, -1], point: [0.8172, 0.1333, 0.0628],
     lower: -6.283185307179586, upper: 6.283185307179586, velocity: 3.141592653589793}
  - {name: wrist_3_joint,       type: revolute, axis: [0, 1, 0],  point: [0.8172, 0.2329, 0.0628],
     lower: -6.283185307179586, upper: 6.283185307179586, velocity: 3.141592653589793}
frames:
  - {name: base_link,      after_joint: null,                xyz: [0, 0, 0],                rpy: [0, 0, 0]}
  - {name: shoulder_link,  after_joint: shoulder_pan_joint,  xyz: [0, 0, 0.1625],           rpy: [0, 0, 3.141592653589793]}
  - {name: upper_arm_link, after_joint: shoulder_lift_joint, xyz: [0, 0, 0.1625],           rpy: [1.5707963267948966, 0, 3.141592653589793]}
  - {name: forearm_link,   after_joint: elbow_joint,         xyz: [0.425, 0, 0.1625],       rpy: [1.5707963267948966, 0, 3.141592653589793]}
  - {name: wrist_1_link,   after_joint: wrist_1_joint,       xyz: [0.8172, 0.1333, 0.1625], rpy: [1.5707963267948966, 0, 3.141592653589793]}
  - {name: wrist_2_link,   after_joint: wrist_2_joint,       xyz: [0.8172, 0.1333, 0.0628], rpy: [3.141592653589793, 0, 3.141592653589793]}
  - {name: wrist_3_link,   after_joint: wrist_3_joint,       xyz: [0.8172, 0.2329, 0.0628], rpy: [1.5707963267948966, 0, 3.141592653589793]}
  - {name: tool0,          after_joint: wrist_3_joint,       xyz: [0.8172, 0.2329, 0.0628], rpy: [1.5707963267948966, 0, 3.141592653589793]}
