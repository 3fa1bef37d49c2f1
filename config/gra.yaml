# Every gra_node parameter with its default. Use: ros2 run gra_ros gra_node --ros-args --params-file config/gra.yaml
gra:
  ros__parameters:
    frame_id: world                 # scene frame; meshes' initial poses and ObjectPoses must be in it
    end_effector_files: [""]        # [""] = every YAML in share/gra_ros/config/end_effectors
    scene_file: ""                  # scene YAML loaded at start ("" = start empty), e.g. config/scenes/default_tabletop.yaml
    n_samples: 500                  # N: grasp configurations evaluated per end-effector per service call
    theta_deg: 15.0                 # Theta: rotation step about the contact normal
    max_grasps: 20                  # grasps returned when the request's max_grasps is 0
    pose_tolerance_m: 0.001         # pose changes below this (and below pose_tolerance_deg) do not re-analyse
    pose_tolerance_deg: 0.5
    max_faces: 2000000              # larger meshes are rejected
    pending_pose_timeout_s: 10.0    # a pose for an unknown id waits this long for its mesh
    initial_epsilon_deg: 0.0        # clustering (paper IV-A)
    epsilon_step_deg: 5.0
    max_epsilon_deg: 30.0
    target_ratio: 0.8
    normal_tolerance_deg: 20.0      # delta (IV-C), when an end-effector file sets none
    spin_step_deg: 30.0             # spin sampling about the first contact's normal (IV-C)
    pruning_tolerance_m: 0.0005     # geometry this far below a surface still prunes it (IV-B)
    seed: 0                         # grasp sampling seed: a fixed seed gives repeatable answers
    debounce_s: 0.05                # after a mesh or parameter change, wait this long so a burst lands in one analysis
    marker_simplify_m: 0.001        # marker outlines simplified this much (display only; ~/surfaces is exact)
