name: decorator_list
root:
  inverter: [dummy_status, dummy_status]
