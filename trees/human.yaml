name: human
description: "Human supervisor: a person chooses object and primitive (paper, Sec. V)"
params:
  t_r: 0.9            # target recognition threshold
  steps_per_object: 2 # 2N timesteps
  choices: 8          # rejected choices in a row before the episode fails
root:
  selector:
    - target_extracted                      # SUCCESS ends the episode
    - success_is_running:                   # one timestep; done -> keep going
        sequence:
          name: timestep
          memory: true                      # wait for the person, resume a long action
          children:
            - within_step_limit: {per_object: $steps_per_object}
            - target_in_bin
            - observe
            - segment: {method: auto}
            - recognize_target: {method: auto, threshold: $t_r}
            - retry:                        # a choice with no valid action: choose again
                times: $choices
                child: human_select
            - execute
