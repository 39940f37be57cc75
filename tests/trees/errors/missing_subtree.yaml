name: missing_subtree
root:
  sequence:
    - subtree: {file: ../sub/nope.yaml}
