name: unknown_top
parms:
  t: 1
root: dummy_status
