name: choices
root:
  sequence:
    - dummy_config: {count: 1, order: largest}
