# Each timestep: push the target while fewer than one push was made in a row, else grasp
# another object, else grasp the target. A grasp must reset the streak, so on a heap of
# the target and one other object the actions are push, grasp, push, grasp the target
# (tests/test_episode_outcomes.py).
name: push_then_grasp
params:
  t_thresh: 0.15
root:
  selector:
    - target_extracted
    - success_is_running:
        sequence:
          memory: true
          children:
            - within_step_limit: {max: 8}
            - target_in_bin
            - observe
            - segment
            - recognize_target
            - rank_objects
            - selector:
                - sequence: [push_streak_below: {max: 1}, plan_push: {objects: target}]
                - plan_grasp: {threshold: $t_thresh, objects: others}
                - plan_grasp: {threshold: $t_thresh, objects: target}
            - execute
