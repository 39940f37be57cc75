name: ill_typed_param
params:
  t: high
root:
  dummy_config: {count: 1, threshold: $t}
