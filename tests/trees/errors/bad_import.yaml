name: bad_import
imports:
  - no_such_leaf_module_xyz
root: dummy_status
