name: preempted_random
description: "Preempted Random: the target first, the others in random order (paper, Sec. V)"
params:
  t_thresh: 0.15      # grasp threshold for every object (paper, sim)
  t_r: 0.9            # target recognition threshold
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
            - rank_objects: {order: random, target_first: true}
            - plan_grasp: {policies: [suction, parallel_jaw], threshold: $t_thresh}
            - execute
