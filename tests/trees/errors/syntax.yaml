name: syntax
root:
  sequence:
    - dummy_status
   - dummy_status
