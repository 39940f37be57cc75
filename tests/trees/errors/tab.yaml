name: tab
root:
	dummy_status
