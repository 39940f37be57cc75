name: unknown_arg
root:
  sequence:
    - dummy_config: {count: 1, treshold: 0.5}
