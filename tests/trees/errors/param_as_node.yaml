name: param_as_node
params: {leaf: dummy_status}
root:
  sequence: [$leaf]
