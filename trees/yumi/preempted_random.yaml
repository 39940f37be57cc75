# A robot variant (docs/yumi.md). trees/yumi/ lies outside trees/*.yaml, so a bench of the
# simulated policies (bt-search bench trees/*.yaml) leaves the robot variants out.
name: yumi_preempted_random
description: "preempted_random.yaml with the paper's physical-robot threshold (t_thresh 0.10; appendix, Physical Policy Parameters); docs/yumi.md"
params:
  t_thresh: 0.10      # grasp threshold for every object (paper, physical)
root:
  subtree: {file: ../preempted_random.yaml, params: {t_thresh: $t_thresh}}
