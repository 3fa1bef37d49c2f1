# One end-effector grasp.

string end_effector           # end-effector name
string grasp_mode             # grasp mode name
geometry_msgs/Pose pose       # end-effector frame in the scene frame (m, unit quaternion); for candidate grasps in a request: in the target's object frame
float64 aperture              # m, largest distance between two contacts (finger opening at contact)
geometry_msgs/Point[] contacts  # contact points, one per MCG contact, same frame as pose, m
float64 score                 # higher is better, in [0, 1]; see msg_docs/select_end_effector.md for its definition
# How to execute it (filled in answers; ignored in candidate_grasps). Scene frame, m, unit vectors.
geometry_msgs/Pose mount_pose            # the mount frame (mount_frame, the link the arm commands) at the grasp
geometry_msgs/Pose pre_grasp_pose        # the end-effector (tool) frame approach_distance before the grasp
geometry_msgs/Vector3 approach_direction # unit: the direction the hand moves in from pre_grasp_pose to pose
float64 approach_distance                # m over which that straight approach of the open hand was checked collision-free
geometry_msgs/Vector3 retreat_direction  # unit: the direction the hand moves in after closing, the object held
float64 retreat_distance                 # m over which that retreat (hand and object) was checked collision-free
float64 pre_grasp_aperture               # m, the hand's opening before it closes (pads' separation for parallel modes)
string mount_frame                       # name of the mount frame (end-effector YAML mount_frame.name)
