name: learned
description: "Ours: a learned action selector (fitted Q-iteration on our own rollouts, training-split heaps) scores every visible object's grasps and push each timestep and performs the best; the paper's guards, step limit and push streak stay in the tree"
params:
  t_r: 0.9            # target recognition threshold
  push_limit: 3       # after 3 pushes in a row only grasps are considered
  steps_per_object: 2 # 2N timesteps
  model: ""           # the selector checkpoint ("": the shipped models/selector.pt)
  threshold: 0.0      # least value Q worth doing (0: any action that can be planned)
  min_quality: 0.0    # least planned quality of a grasp worth trying (0: any)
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
                name: choose
                children:
                  - sequence:
                      name: any primitive
                      children:
                        - push_streak_below: {max: $push_limit}
                        - choose_action: {model: $model, threshold: $threshold,
                                          min_quality: $min_quality,
                                          per_object: $steps_per_object}
                  - choose_action: {name: grasps only, model: $model, threshold: $threshold,
                                    min_quality: $min_quality, per_object: $steps_per_object,
                                    primitives: [suction, parallel_jaw]}
            - execute
