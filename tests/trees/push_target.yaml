# Push the target and nothing else, every timestep, with the default step limit (2N):
# an episode that can end only at the step limit (tests/test_episode_outcomes.py).
name: push_target
root:
  selector:
    - target_extracted
    - success_is_running:
        sequence:
          memory: true
          children:
            - within_step_limit
            - target_in_bin
            - observe
            - segment
            - recognize_target
            - rank_objects
            - plan_push: {objects: target}
            - execute
