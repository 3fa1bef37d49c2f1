# A two-finger parallel-jaw gripper (Robotiq 2F-85-like), paper Sec. VI.
# End-effector frame: origin between the finger pads, z = approach direction (towards the object),
# fingers close along y. Lengths in m, angles in degrees.
# Dimensions: Robotiq 2F-85 stroke 0-85 mm; fingertip link 27 mm wide and 57 mm long, base 85 x 75 x 93 mm, as
# measured from the collision meshes robotiq_description/meshes/collision/2f_85/{left_finger_tip,robotiq_base}.stl
# of PickNikRobotics/ros2_robotiq_gripper (BSD-3-Clause, commit 3b6cf8ff9106384e72c23de7d3ba989fb6b41141).
# The linkage between base and fingertips is not modelled (the base sits 6 cm behind the pads).
# Both modes are parallel (two pads facing each other along the line between them): the fingers close along that
# line until each first touches the object inside its finger box's face (27 x 57 mm), and the edge bounds the
# opening, the pads' separation along the line (msg_docs/select_end_effector.md, "Closing to first touch").
name: parallel_gripper
description: Parallel-jaw gripper (Robotiq 2F-85-like), 0-85 mm opening, 27 mm wide fingertips.
source_data: Robotiq 2F-85 collision meshes, PickNikRobotics/ros2_robotiq_gripper @ 3b6cf8ff (BSD-3-Clause)
contact_radius: 0.008      # r: a pad contact is approximated by a disk of this radius
line_contact_radius: 0.0015 # a pad on a handle or a thin side touches a strip (3 mm: a spoon's handle side)
contact_width: 0.012       # upsilon: clearance a finger needs next to a contact (its thickness)
normal_tolerance_deg: 15   # delta: how far a surface normal may be from the pad normal
finger_clearance: 0.002    # m between pad and surface when a grasp pose is collision-checked
approach: [0, 0, 1]           # the hand moves along +z (hand frame) to reach the object (older files: approach_axis)
# The link the arm commands and the tool frame's pose in it (robotiq_85_base_link of the same URDF: its origin on
# the coupling face, z towards the fingers, fingers closing along its x). Fingertip links start 98.3 mm out
# (knuckle 54.9 + finger -3.8 + tip joint 47.2 mm, robotiq_2f_85_macro.urdf.xacro); the pads' contact line 4 mm
# from their 57 mm tips: 150 mm. Our y (closing) is its x: the tool frame is turned -90 deg about z.
mount_frame: {name: robotiq_85_base_link, tool_position: [0.0, 0.0, 0.150], tool_rpy_deg: [0, 0, -90]}
modes:
  - name: fingertip
    # the contact sits at the tip of the pads: the fingers end 4 mm beyond it (pinches thin parts on a table)
    pre_grasp_aperture: 0.085  # m: the hand opens fully before it closes (narrower where that collides)
    contacts:
      - {name: left_pad, position: [0.0, 0.0425, 0.0], normal: [0, -1, 0]}
      - {name: right_pad, position: [0.0, -0.0425, 0.0], normal: [0, 1, 0]}
    edges:
      - {between: [0, 1], min: 0.0, max: 0.085}
  - name: deep
    # same pads, but the object sits 3 cm deeper between the fingers (more stable, needs more free space)
    pre_grasp_aperture: 0.085
    mount_frame: {tool_position: [0.0, 0.0, 0.120]}  # the tool point 3 cm closer to the coupling
    contacts:
      - {name: left_pad, position: [0.0, 0.0425, 0.0], normal: [0, -1, 0]}
      - {name: right_pad, position: [0.0, -0.0425, 0.0], normal: [0, 1, 0]}
    edges:
      - {between: [0, 1], min: 0.0, max: 0.085}
    collision:
      - {name: palm, size: [0.075, 0.085, 0.093], center: [0.0, 0.0, -0.0765]}
      - {name: left_finger, attached_to: 0, size: [0.027, 0.01, 0.057], center: [0.0, 0.005, 0.0055]}
      - {name: right_finger, attached_to: 1, size: [0.027, 0.01, 0.057], center: [0.0, 0.005, 0.0055]}
# Boxes: attached_to -1 = fixed in the end-effector frame; k = moves with contact k, centre given in the
# contact's frame (x = end-effector x, y = behind the pad, z = approach axis).
collision:
  - {name: palm, size: [0.075, 0.085, 0.093], center: [0.0, 0.0, -0.1065]}
  - {name: left_finger, attached_to: 0, size: [0.027, 0.01, 0.057], center: [0.0, 0.005, -0.0245]}
  - {name: right_finger, attached_to: 1, size: [0.027, 0.01, 0.057], center: [0.0, 0.005, -0.0245]}
