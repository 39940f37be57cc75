name: cycle_a
root:
  sequence:
    - dummy_status
    - subtree: {file: cycle_b.yaml}
