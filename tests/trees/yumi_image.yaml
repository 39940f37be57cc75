name: yumi_image
description: "YuMi end-to-end test tree: image-only leaves (classical segmentation, a test colour recognizer, suction grasps from the test's image planner, pushes through the visible centroid), the paper's physical thresholds"
imports: [yumi_test_leaves]
params: {t_thresh: 0.10, t_high: 0.50}
root:
  selector:
    - target_extracted
    - success_is_running:
        sequence:
          name: timestep
          memory: true
          children:
            - within_step_limit: {per_object: 2}
            - target_in_bin
            - observe
            - segment: {method: classical}
            - yumi_test_recognize: {threshold: 0.6}
            - rank_objects: {order: largest_first, target_first: true}
            - selector:
                - plan_grasp: {policies: [suction], threshold: $t_high, target_threshold: $t_thresh}
                - sequence: [push_streak_below: {max: 3}, plan_push: {center: visible}]
            - execute
