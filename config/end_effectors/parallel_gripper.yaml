# A two-finger parallel-jaw gripper (Robotiq 2F-85-like), paper Sec. VI.
# End-effector frame: origin between the finger pads, z = approach direction (towards the object),
# fingers close along y. Lengths in m, angles in degrees.
name: parallel_gripper
description: Parallel-jaw gripper, 0-85 mm opening, 20 mm wide finger pads.
contact_radius: 0.008      # r: a pad contact is approximated by a disk of this radius
contact_width: 0.012       # upsilon: clearance a finger needs next to a contact (its thickness)
normal_tolerance_deg: 15   # delta: how far a surface normal may be from the pad normal
finger_clearance: 0.002    # m between pad and surface when a grasp pose is collision-checked
approach_axis: [0, 0, 1]
modes:
  - name: fingertip
    contacts:
      - {name: left_pad, position: [0.0, 0.0425, 0.0], normal: [0, -1, 0]}
      - {name: right_pad, position: [0.0, -0.0425, 0.0], normal: [0, 1, 0]}
    edges:
      - {between: [0, 1], min: 0.0, max: 0.085}
  - name: deep
    # same pads, but the object sits 3 cm deeper between the fingers (more stable, needs more free space)
    contacts:
      - {name: left_pad, position: [0.0, 0.0425, 0.0], normal: [0, -1, 0]}
      - {name: right_pad, position: [0.0, -0.0425, 0.0], normal: [0, 1, 0]}
    edges:
      - {between: [0, 1], min: 0.0, max: 0.085}
    collision:
      - {name: palm, size: [0.03, 0.13, 0.05], center: [0.0, 0.0, -0.045]}
      - {name: left_finger, attached_to: 0, size: [0.02, 0.01, 0.055], center: [0.0, 0.005, 0.0125]}
      - {name: right_finger, attached_to: 1, size: [0.02, 0.01, 0.055], center: [0.0, 0.005, 0.0125]}
# Boxes: attached_to -1 = fixed in the end-effector frame; k = moves with contact k, centre given in the
# contact's frame (x = end-effector x, y = behind the pad, z = approach axis).
collision:
  - {name: palm, size: [0.03, 0.13, 0.05], center: [0.0, 0.0, -0.075]}
  - {name: left_finger, attached_to: 0, size: [0.02, 0.01, 0.055], center: [0.0, 0.005, -0.0175]}
  - {name: right_finger, attached_to: 1, size: [0.02, 0.01, 0.055], center: [0.0, 0.005, -0.0175]}
