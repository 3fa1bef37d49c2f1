# What one end-effector can do on the requested target in the current scene (paper Sec. V-C).

string name                   # end-effector name
bool feasible                 # true when at least one collision-free grasp was found
string reason                 # why not, when feasible is false (empty otherwise)
float64 graspable_area        # m^2, total area of this end-effector's graspable subsurfaces on the target
uint32 surface_count          # number of graspable subsurfaces on the target
uint32 valid_grasp_count      # collision-free grasps found (generated or kept from the candidates)
float64 computation_time      # s, time spent on this end-effector for this request
