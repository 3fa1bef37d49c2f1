# The embedded default scene: a cluttered tabletop of real YCB scans and primitives.
# Meshes: data/meshes/ (see NOTICE.md). Frame: world, z up, table top at z = 0.625 m. Lengths in m.
frame_id: world
objects:
  - id: table
    mesh: pybullet_table.obj
    obstacle: true
  - id: cracker_box
    mesh: ycb_003_cracker_box.obj
    pose: {position: [0.0, 0.0, 0.6282]}
  - id: spacer_block            # 3 mm from the cracker box's +x face: pruning cuts its footprint out of that face
    primitive: {box: [0.05, 0.05, 0.08]}
    pose: {position: [0.051, 0.0, 0.665]}
  - id: sugar_box
    mesh: ycb_004_sugar_box.obj
    pose: {position: [0.17, -0.12, 0.625], rpy_deg: [0, 0, 25]}
  - id: soup_can
    mesh: ycb_005_tomato_soup_can.obj
    pose: {position: [-0.12, -0.22, 0.625]}
  - id: mug
    mesh: ycb_025_mug.obj
    pose: {position: [0.10, 0.13, 0.6255], rpy_deg: [0, 0, 60]}
  - id: gelatin_box
    mesh: ycb_009_gelatin_box.obj
    pose: {position: [-0.2, 0.12, 0.6255], rpy_deg: [0, 0, -15]}
  - id: tape_roll
    primitive: {annulus: {r_min: 0.038, r_max: 0.0485, height: 0.049, sections: 32}}
    pose: {position: [-0.25, -0.05, 0.6495]}
  - id: bottle
    primitive: {cylinder: {radius: 0.03, height: 0.2, sections: 48}}
    pose: {position: [0.3, 0.1, 0.725]}
