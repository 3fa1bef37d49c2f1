# A known object model, sent once per object (or again to replace it).
# The mesh is in the object's own frame; where the object is comes from ObjectPoses
# (or from initial_pose below when the sender knows it).

uint8 ADD=0      # add the object, or replace the one with the same id
uint8 REMOVE=1   # remove the object with this id (mesh is ignored)

std_msgs/Header header        # frame_id: the scene frame that initial_pose is in (must equal the node's frame_id parameter)
string id                     # unique object id, e.g. "cracker_box_1"
uint8 operation               # ADD or REMOVE
bool is_obstacle              # true: static obstacle (table, shelf): collides, never a grasp target
shape_msgs/Mesh mesh          # triangles in the object frame, vertices in metres, outward winding (counter-clockwise seen from outside)
bool has_initial_pose         # true: initial_pose is valid and places the object at once; false: wait for ObjectPoses
geometry_msgs/Pose initial_pose  # object frame in the scene frame (m, unit quaternion)
