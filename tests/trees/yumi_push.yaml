name: yumi_push
description: "YuMi command-line test tree: pushes only (classical segmentation, the push planner on the visible surface), at most two actions; it needs no grasp planner, so bt-search run drives the virtual controller with it"
root:
  selector:
    - target_extracted
    - success_is_running:
        sequence:
          name: timestep
          memory: true
          children:
            - within_step_limit: {max: 2}
            - observe
            - segment: {method: classical}
            - rank_objects: {order: largest_first, target_first: false}
            - plan_push: {center: visible}
            - execute
