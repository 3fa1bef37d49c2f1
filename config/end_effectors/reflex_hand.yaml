# A three-finger ReFlex-like hand (paper Fig. 2 and Sec. VI): a thumb opposing two fingers that can swivel
# about the palm normal. End-effector frame: origin at the centre of the fingertips, z = approach direction.
# Lengths in m, angles in degrees.
name: reflex_hand
description: Three-finger ReFlex-like hand; fingers 1 and 2 swivel +-30 deg, 10-130 mm between thumb and fingers.
contact_radius: 0.01
line_contact_radius: 0.002 # a finger on a handle or a thin side touches a strip (4 mm: a spoon handle, a marker)
contact_width: 0.02
normal_tolerance_deg: 20
finger_clearance: 0.002
approach: [0, 0, 1]           # the hand moves along +z (hand frame) to reach the object (older files: approach_axis)
# No published kinematics used: the mount is taken at the back face of the palm box below (z = -0.11 m).
mount_frame: {name: reflex_mount, tool_position: [0.0, 0.0, 0.11], tool_rpy_deg: [0, 0, 0]}
modes:
  - name: tripod
    pre_grasp_aperture: 0.13   # m: fully open before closing (narrower where that collides)
    contacts:
      - {name: thumb, position: [0.0, -0.035, 0.0], normal: [0, 1, 0]}
      - name: finger_1
        position: [0.03, 0.035, 0.0]
        normal: [0, -1, 0]
        rotation: {axis: [0, 0, 1], min_deg: -30, max_deg: 30}
      - name: finger_2
        position: [-0.03, 0.035, 0.0]
        normal: [0, -1, 0]
        rotation: {axis: [0, 0, 1], min_deg: -30, max_deg: 30}
    edges:
      - {between: [0, 1], min: 0.01, max: 0.13}
      - {between: [0, 2], min: 0.01, max: 0.13}
      - {between: [1, 2], min: 0.03, max: 0.09}
  - name: pinch
    # fingers 1 and 2 swivelled 90 deg to face each other; the thumb stays back. A parallel mode: the fingers
    # close along the line between them until they first touch (msg_docs/select_end_effector.md)
    pre_grasp_aperture: 0.11
    contacts:
      - {name: finger_1, position: [0.03, 0.03, 0.0], normal: [-1, 0, 0]}
      - {name: finger_2, position: [-0.03, 0.03, 0.0], normal: [1, 0, 0]}
    edges:
      - {between: [0, 1], min: 0.0, max: 0.11}
    collision:
      - {name: palm, size: [0.1, 0.1, 0.05], center: [0.0, 0.0, -0.085]}
      - {name: thumb, size: [0.025, 0.012, 0.04], center: [0.0, -0.05, -0.045]}
      - {name: finger_1, attached_to: 0, size: [0.025, 0.012, 0.07], center: [0.0, 0.006, -0.025]}
      - {name: finger_2, attached_to: 1, size: [0.025, 0.012, 0.07], center: [0.0, 0.006, -0.025]}
collision:
  - {name: palm, size: [0.1, 0.1, 0.05], center: [0.0, 0.0, -0.085]}
  - {name: thumb, attached_to: 0, size: [0.025, 0.012, 0.07], center: [0.0, 0.006, -0.025]}
  - {name: finger_1, attached_to: 1, size: [0.025, 0.012, 0.07], center: [0.0, 0.006, -0.025]}
  - {name: finger_2, attached_to: 2, size: [0.025, 0.012, 0.07], center: [0.0, 0.006, -0.025]}
