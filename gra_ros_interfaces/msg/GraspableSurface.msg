# One graspable subsurface: where one contact of one end-effector mode can be placed on one object,
# for one feasible contact->surface assignment (paper Sec. IV-C).

string object_id              # the object the region lies on
string end_effector           # end-effector name, as in its YAML file
string grasp_mode             # grasp mode (motion constraint graph) name of that end-effector
uint32 contact_index          # which MCG contact this region is for (0-based, order of the YAML file)
uint32 assignment_id          # regions sharing (object_id, end_effector, grasp_mode, assignment_id) belong to one assignment: place every contact on its region at once
geometry_msgs/Vector3 normal  # area-weighted mean outward surface normal, unit vector, scene frame
float64 area                  # region area in m^2
shape_msgs/Mesh region        # the region as triangles on the object's mesh (indexed, shared corners), vertices in the scene frame, m
