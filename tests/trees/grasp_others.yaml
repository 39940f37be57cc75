# Grasp anything but the target (tests/test_episode_outcomes.py: the target lying on the
# rim leaves the bin when the heap settles after an action).
name: grasp_others
params:
  t_thresh: 0.15
root:
  selector:
    - target_extracted
    - success_is_running:
        sequence:
          memory: true
          children:
            - within_step_limit: {max: 5}
            - target_in_bin
            - observe
            - segment
            - recognize_target
            - rank_objects
            - plan_grasp: {threshold: $t_thresh, objects: others}
            - execute
