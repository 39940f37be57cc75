description: no name here
root: dummy_status
