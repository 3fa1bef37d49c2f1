# Poses of many objects at once, all in header.frame_id (which must equal the node's frame_id parameter).
# ids[i] is placed at poses[i]; both arrays must have the same length.

std_msgs/Header header        # frame_id: the scene frame; stamp: when the poses were observed
string[] ids                  # object ids, as sent in ObjectMesh.id
geometry_msgs/Pose[] poses    # object frame in the scene frame: position in m, orientation a quaternion (normalised by the node; zero or NaN rejected)
