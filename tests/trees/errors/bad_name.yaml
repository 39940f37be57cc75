name: not an identifier
root: dummy_status
