# One end-effector grasp.

string end_effector           # end-effector name
string grasp_mode             # grasp mode name
geometry_msgs/Pose pose       # end-effector frame in the scene frame (m, unit quaternion); for candidate grasps in a request: in the target's object frame
float64 aperture              # m, largest distance between two contacts (finger opening at contact)
geometry_msgs/Point[] contacts  # contact points, one per MCG contact, same frame as pose, m
float64 score                 # higher is better, in [0, 1]; see msg_docs/select_end_effector.md for its definition
