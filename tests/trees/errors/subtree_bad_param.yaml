name: subtree_bad_param
root:
  subtree:
    file: ../sub/part.yaml
    params: {expcet: 2}
