name: leaf_only
root: {dummy_status: {name: from common}}
