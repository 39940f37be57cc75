name: choices_list
root:
  dummy_config:
    count: 1
    policies: [suction, paralel_jaw]
