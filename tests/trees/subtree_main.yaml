name: subtree_main
params:
  outer_value: 5
root:
  sequence:
    - dummy_writer: {value: $outer_value}
    - subtree: {file: sub/part.yaml, params: {expect: $outer_value, grace: 3}}
    - subtree:
        file: sub/part.yaml
        name: second copy
    - subtree: sub/common/leaf.yaml
