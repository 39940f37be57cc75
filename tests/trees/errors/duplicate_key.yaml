name: duplicate_key
root:
  dummy_config:
    count: 1
    count: 2
