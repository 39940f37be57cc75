name: composite_no_children
root:
  sequence:
    memory: true
