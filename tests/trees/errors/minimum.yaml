name: minimum
root:
  dummy_config: {count: 0}
