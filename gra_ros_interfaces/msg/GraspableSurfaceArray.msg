# Every graspable subsurface of the current scene, for every configured end-effector and grasp mode.

std_msgs/Header header        # frame_id: the scene frame; stamp: when the analysis finished
uint64 scene_version          # increases by one with every accepted scene change; the analysis is of this version
float64 computation_time      # s, wall time of the analysis that produced this array
GraspableSurface[] surfaces   # all regions, grouped by end_effector, grasp_mode, object_id, assignment_id
string[] object_ids           # every object (obstacles included) placed in the analysed scene; meshes still waiting for a pose are not
string[] pending_ids          # objects of the scene still analysed in the background (a new mesh): no surfaces here yet; a later array (same or newer scene_version) has them
