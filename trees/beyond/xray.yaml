name: xray
description: "X-Ray's search order in Largest-First + Pushing: while the target is hidden, remove first the objects that cover most of its predicted occupancy (X-Ray, Danielczuk et al. 2020); once it is seen, Largest-First + Pushing"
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
            - selector:
                name: rank
                children:
                  - sequence:
                      name: target seen
                      children:
                        - target_visible
                        - rank_objects: {order: largest_first, target_first: true}
                  - sequence:
                      name: target hidden
                      children:
                        - predict_occupancy
                        - rank_objects: {order: occupancy, target_first: true}
            - selector:
                - plan_grasp: {policies: [suction, parallel_jaw],
                               threshold: $t_high, target_threshold: $t_thresh}
                - sequence: [push_streak_below: {max: $push_limit}, plan_push]
            - execute
