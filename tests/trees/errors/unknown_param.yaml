name: unknown_param
params:
  t_high: 0.3
root:
  sequence:
    - dummy_config: {count: 1, threshold: $t_hihg}
