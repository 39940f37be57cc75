# No grasp can reach t_thresh (a param above every quality), so every timestep pushes,
# guarded by push_streak_below with its default max: the episode ends on the streak
# guard (tests/test_episode_outcomes.py).
name: push_streak
params:
  t_thresh: 1.5
  steps: 10
root:
  selector:
    - target_extracted
    - success_is_running:
        sequence:
          memory: true
          children:
            - within_step_limit: {max: $steps}
            - target_in_bin
            - observe
            - segment
            - recognize_target
            - rank_objects
            - selector:
                - plan_grasp: {threshold: $t_thresh}
                - sequence: [push_streak_below, plan_push]
            - execute
