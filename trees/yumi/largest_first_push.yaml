# A robot variant (docs/yumi.md). trees/yumi/ lies outside trees/*.yaml, so a bench of the
# simulated policies (bt-search bench trees/*.yaml) leaves the robot variants out.
name: yumi_largest_first_push
description: "largest_first_push.yaml with the paper's physical-robot thresholds (t_thresh 0.10, t_high 0.50 with pushing; appendix, Physical Policy Parameters); docs/yumi.md"
params:
  t_thresh: 0.10      # grasp threshold for the target (paper, physical)
  t_high: 0.50        # for the other objects: 0.50 with pushing (0.30 without)
root:
  subtree: {file: ../largest_first_push.yaml, params: {t_thresh: $t_thresh, t_high: $t_high}}
