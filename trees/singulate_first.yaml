name: singulate_first
description: "Ours: grasp the target when possible (never the same failing grasp twice); remove what lies on it; once nothing does and it still cannot be grasped, push it once into free space; else go on largest first; give up only when no grasp at all is left"
params:
  t_thresh: 0.15      # grasp threshold for the target (paper, sim)
  t_high: 0.30        # grasp threshold for every other object
  t_r: 0.9            # target recognition threshold
  push_limit: 3       # a 4th push in a row fails the search
  singulate_pushes: 1 # pushes of the visible target in a row before clearing around it
  steps_per_object: 2 # 2N timesteps
root:
  selector:
    - target_extracted
    - success_is_running:
        sequence:
          name: timestep
          memory: true
          children:
            - within_step_limit: {per_object: $steps_per_object}
            - target_in_bin
            - observe
            - segment: {method: auto}
            - recognize_target: {method: auto, threshold: $t_r}
            - rank_objects: {order: occluders_first, target_first: true}
            - selector:
                name: choose
                children:
                  - plan_grasp: {name: grasp target, objects: target, threshold: $t_thresh, avoid_failed: true}
                  - sequence:
                      name: singulate target
                      children:
                        - target_uncovered
                        - push_streak_below: {max: $singulate_pushes}
                        - plan_push: {objects: target, center: visible}
                  - plan_grasp: {name: clear occluders, objects: others, threshold: $t_high, avoid_failed: true}
                  - sequence:
                      name: push anything
                      children: [push_streak_below: {max: $push_limit}, plan_push: {center: visible}]
                  - plan_grasp: {name: last resort, threshold: 0.0, avoid_failed: true}
            - execute
