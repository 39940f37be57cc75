name: unknown_node
root:
  sequence:
    - dummy_status
    - dummy_confg: {count: 1}
