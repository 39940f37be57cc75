name: missing_arg
root:
  selector:
    - dummy_status
    - dummy_config: {threshold: 0.5}
