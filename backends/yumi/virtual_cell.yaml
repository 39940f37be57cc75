# The cell that `bt-search yumi-virtual` simulates (a test and rehearsal tool), and the
# default of `bt-search run --backend yumi`. A lab copies this file, puts its own
# calibration, bin, drop points and homes in it and passes it as --robot-config FILE.
# Units: metres, m/s, degrees, newtons, seconds. Frames: "robot" is the YuMi's base frame
# (x forward, z up, the frame RAPID's wobj0 uses); "world" is the bin's frame (origin at
# the centre of the bin's inner floor, x along inner_size[0], z up): what the camera's
# observations and the planners' actions are expressed in.
calibration:
  # camera pose in the robot frame (a hand-eye calibration's output); OpenCV axes
  T_robot_camera:
    - [0.0, 1.0, 0.0, 0.30]
    - [1.0, 0.0, 0.0, 0.00]
    - [0.0, 0.0, -1.0, 0.77]
    - [0.0, 0.0, 0.0, 1.0]
  # the bin's frame in the robot frame (measured, e.g. by jogging the TCP to its corners)
  T_robot_bin:
    - [0.0, -1.0, 0.0, 0.30]
    - [1.0, 0.0, 0.0, 0.00]
    - [0.0, 0.0, 1.0, 0.02]
    - [0.0, 0.0, 0.0, 1.0]
bin: {inner_size: [0.40, 0.30], wall_height: 0.10, wall_thickness: 0.01}
arms:
  # one RAPID task (and server port) per arm: the port is the --robot port + port_offset.
  # shoulder: the arm's first joint in the robot frame; reach: IRB 14000's published
  # 0.559 m, measured to the wrist flange (the TCP minus tool_length along the tool's z).
  left:
    task: T_ROB_L
    port_offset: 0
    tool: suction
    tool_length: 0.15
    shoulder: [0.054, 0.0725, 0.415]
    reach: 0.559
    drop: [0.30, 0.34, 0.20]
    home: [0.22, 0.38, 0.36]
  right:
    task: T_ROB_R
    port_offset: 1
    tool: parallel_jaw
    tool_length: 0.136
    shoulder: [0.054, -0.0725, 0.415]
    reach: 0.559
    drop: [0.30, -0.34, 0.20]
    home: [0.22, -0.38, 0.36]
push_arm: right          # pushes use the closed parallel-jaw gripper
# every commanded TCP position must lie in this box (robot frame)
workspace: {min: [0.05, -0.50, 0.0], max: [0.60, 0.50, 0.55]}
safety:
  min_height: 0.002      # the tool's lowest point stays this far above the bin's floor
  floor_stop: 0.01       # a grasp lower than that by at most this much is raised to it
  wall_margin: 0.002     # below the rim, the TCP stays this far inside the walls
  max_tilt_deg: 60       # the tool's z axis within this of straight down
speeds:                  # m/s (TCP) and deg/s (reorientation)
  travel: 0.20
  approach: 0.05
  push: 0.10
  lift: 0.10
  orientation: 90
  max: 0.25              # the cap: any faster command is refused before it is sent
  max_orientation: 180
motion:
  pregrasp_height: 0.10  # pre-grasp this far above the grasp (the rollouts' descent check)
  lift_above_rim: 0.15   # the lift ends this far above the rim
  push_above: 0.08       # a push starts and ends this far above its line
  seal_wait: 0.2         # s to wait for the vacuum to seal
gripper: {max_opening: 0.05, grip_force: 20}
timeouts:                # s
  connect: 3.0
  reply: 5.0             # for requests that do not move
  motion_margin: 3.0     # a move may take its distance / speed plus this
  camera: 10.0           # for a frame
push_check:              # did a push move anything? the depth before and after it
  corridor: 0.05         # m: look within this of the push line (its start to its end)
  depth_change: 0.01     # m: a pixel changed if its depth did by more than this
  min_area: 0.0002       # m^2 (2 cm^2): moved if at least this much surface changed
camera: {width: 320, height: 240}
