name: xray_always
description: "X-Ray's search order at every timestep in Largest-First + Pushing: the recognised target first, then the visible objects by how much of the target's predicted occupancy they cover (X-Ray, Danielczuk et al. 2020), whether or not the target is seen"
params:
  t_thresh: 0.15      # grasp threshold for the target (paper, sim)
  t_high: 0.30        # grasp threshold for other objects when pushing is allowed
  t_r: 0.9            # target recognition threshold
  push_limit: 3       # a 4th push in a row fails the search
  steps_per_object: 2 # 2N timesteps
root:
  selector:
    - target_extracted                      # SUCCESS ends the episode
    - success_is_running:                   # one timestep; done -> keep going
        sequence:
          name: timestep
          memory: true                      # resume a long action, don't re-plan mid-motion
          children:
            - within_step_limit: {per_object: $steps_per_object}
            - target_in_bin
            - observe
            - segment: {method: auto}
            - recognize_target: {method: auto, threshold: $t_r}
            - predict_occupancy
            - rank_objects: {order: occupancy, target_first: true}
            - selector:
                - plan_grasp: {policies: [suction, parallel_jaw],
                               threshold: $t_high, target_threshold: $t_thresh}
                - sequence: [push_streak_below: {max: $push_limit}, plan_push]
            - execute
