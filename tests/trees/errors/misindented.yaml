name: misindented
root:
  sequence:
    - dummy_config:
      count: 2
