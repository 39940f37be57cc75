name: check_args
root:
  dummy_exclusive: {low: 2, high: 1}
