# Every gra_node parameter with its default (generated from gra_ros/params.py; a test keeps it so).
# Use: ros2 run gra_ros gra_node --ros-args --params-file config/gra.yaml
# '/**' applies it to every node that loads it, in any namespace (e.g. -r __ns:=/left).
/**:
  ros__parameters:
    frame_id: world                 # read-only; scene frame; poses in any other frame are rejected
    end_effector_files: [""]        # [""] = every YAML in share/gra_ros/config/end_effectors
    scene_file: ""                  # read-only; loaded at start ("" = none), e.g. config/scenes/default_tabletop.yaml
    n_samples: 500                  # N: grasp configurations evaluated per end-effector per service call
    theta_deg: 15.0                 # Theta: rotation step about the contact normal, degrees
    max_grasps: 20                  # grasps returned by the service when the request says 0
    approach_distance: 0.1          # approach of the open hand checked before each grasp, m (pre-grasp pose this far back)
    retreat_distance: 0.1           # retreat with the object held checked after each grasp, m
    retreat: lift                   # 'lift' (scene +z) or 'reverse' (back along the approach)
    pose_tolerance_m: 0.001         # pose changes below this (and below pose_tolerance_deg) do not re-analyse
    pose_tolerance_deg: 0.5         # a rotation below this is ignored, degrees
    max_faces: 2000000              # meshes with more faces are rejected
    max_vertices: 1000000           # meshes with more vertices are rejected (before conversion)
    workspace_bound_m: 100.0        # mesh coordinates and positions beyond this are rejected (wrong units, garbage)
    max_candidate_grasps: 20000     # select_end_effector requests with more candidate grasps are refused (send a database in parts)
    cache_mb: 1536.0                # per-mesh result caches, MiB (LRU)
    disk_cache_dir: ""              # persistent result cache ("" = $ROS_HOME/gra_ros/cache or ~/.ros/...)
    disk_cache_mb: 2048.0           # persistent cache bound, MiB (LRU); 0 = off
    analysis_processes: 2           # processes for cold analysis work; 0/1 = none
    answer_processes: 2             # processes answering requests; 0 = in the node
    pending_pose_timeout_s: 10.0    # how long a pose for an unknown id waits for its mesh, s
    initial_epsilon_deg: 0.0        # clustering (paper IV-A)
    epsilon_step_deg: 5.0           # clustering: threshold increment, degrees
    max_epsilon_deg: 30.0           # clustering: largest normal threshold, degrees
    target_ratio: 0.8               # clustering: share of surfaces that must hold a contact
    normal_tolerance_deg: 20.0      # delta (IV-C), when an end-effector file sets none
    spin_step_deg: 30.0             # spin sampling about the first contact's normal (IV-C)
    rotations_per_assignment: 6     # hand rotations refined per assignment (IV-C); fewer = faster, less area
    curved_rotations_per_assignment: 2 # the same for an assignment with a curved strip (line contact)
    pruning_tolerance_m: 0.0005     # geometry this far below a surface still prunes it (IV-B)
    seed: 0                         # random seed of grasp sampling (fixed seed: repeatable answers)
    debounce_s: 0.05                # after a mesh or parameter change, wait this long so a burst lands in one analysis
    marker_simplify_m: 0.001        # marker outlines simplified this much (display only; ~/surfaces is exact)
